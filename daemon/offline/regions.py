"""Named channel subsets: the study's four regions and the sensorimotor strip."""

from __future__ import annotations

from collections.abc import Sequence

REGIONS: dict[str, tuple[str, ...]] = {
    "frontal": ("FCz", "FC3", "FC4", "FT7", "FT8"),
    "central": ("Cz", "C3", "C4", "T7", "T8"),
    "parietal": ("CPz", "CP3", "CP4", "TP7", "TP8"),
    "occipital": ("Pz", "P3", "P4", "P7", "P8"),
}

#: Channel sets the training search may choose from (None = every channel of the recording).
CHANNEL_SETS: dict[str, tuple[str, ...] | None] = {
    "all": None,
    "sensorimotor": (
        "FC5", "FC3", "FC1", "FCz", "FC2", "FC4", "FC6",
        "C5", "C3", "C1", "Cz", "C2", "C4", "C6",
        "CP5", "CP3", "CP1", "CPz", "CP2", "CP4", "CP6",
    ),
    "regions": REGIONS["frontal"] + REGIONS["central"] + REGIONS["parietal"],
}


def _norm(name: str) -> str:
    return name.strip().strip(".").upper()


def resolve(available: Sequence[str], wanted: Sequence[str] | None) -> list[str]:
    """Names of ``available`` matching ``wanted`` (case-insensitive), in ``wanted``'s order.

    Raises
    ------
    ValueError
        A wanted channel is missing.
    """
    if wanted is None:
        return list(available)
    index = {_norm(c): c for c in available}
    missing = [w for w in wanted if _norm(w) not in index]
    if missing:
        raise ValueError(f"recording lacks channels {missing}")
    return [index[_norm(w)] for w in wanted]


def select(recording, wanted: Sequence[str] | None):
    """The recording restricted to ``wanted`` channels (a new Recording)."""
    from daemon.datasets import Recording

    names = resolve(recording.channels, wanted)
    if names == list(recording.channels):
        return recording
    cols = [recording.channels.index(c) for c in names]
    return Recording(recording.data[:, cols], recording.sfreq, names, recording.events,
                     recording.subject, recording.source)
