"""BrainFlow -> Zenoh: any BrainFlow board (OpenBCI, Muse, ..., or the SYNTHETIC board) as a stream.

EEG rows, their names and the sampling rate come from BrainFlow's board description; samples are
microvolts (BrainFlow's unit for EEG). Each chunk's ``t0`` is the board's timestamp of its first
sample (Unix time, BrainFlow's timestamp channel). Non-zero values of the marker channel
(``BoardShim.insert_marker``) become markers on the sample that carries them.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
import zenoh
from brainflow.board_shim import BoardIds, BoardShim, BrainFlowError, BrainFlowInputParams
from brainflow.exit_codes import BrainFlowExitCodes

from adapters.sources.bridge import Poll, run_bridge
from adapters.sources.publisher import BridgeStats, SourceError, StreamPublisher, make_stream_info
from daemon.wire import StreamInfo

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class BoardLayout:
    """Where a board puts its EEG, timestamps and markers in the rows of ``get_board_data``."""

    board_id: int
    name: str
    sfreq: float
    eeg_rows: list[int]
    eeg_names: list[str]
    timestamp_row: int
    marker_row: int | None


class OwnedBoard(BoardShim):
    """A ``BoardShim`` that releases only the session it prepared itself.

    BrainFlow keeps one session per board id and connection parameters in the process, and a
    ``BoardShim`` asks about and releases *that* session, whoever prepared it: a second bridge
    to the same board (whose ``prepare_session`` fails) or a stale ``BoardShim`` collected late
    would release the running bridge's board from under it (seen in CI: a failed test's board,
    kept alive by its traceback, ended the next test's board).
    """

    def __init__(self, board_id: int, input_params: BrainFlowInputParams) -> None:
        self.owns_session = False  # before BoardShim's __init__, which may raise
        super().__init__(board_id, input_params)

    def prepare_session(self) -> None:
        super().prepare_session()
        self.owns_session = True

    def release_session(self) -> None:  # also what BoardShim.__del__ calls
        if self.owns_session:
            self.owns_session = False
            super().release_session()


def board_id_from_text(text: str) -> int:
    """``"SYNTHETIC_BOARD"``, ``"synthetic"`` or ``"-1"`` -> the BrainFlow board id."""
    try:
        return int(text)
    except ValueError:
        pass
    key = text.strip().upper()
    for candidate in (key, f"{key}_BOARD"):
        if candidate in BoardIds.__members__:
            return int(BoardIds[candidate].value)
    raise SourceError(f"unknown BrainFlow board {text!r} (e.g. SYNTHETIC_BOARD, CYTON_BOARD, or a number)")


def board_layout(board_id: int) -> BoardLayout:
    """Read BrainFlow's description of ``board_id``.

    Raises
    ------
    SourceError
        Unknown board, or a board without EEG channels.
    """
    try:
        descr = BoardShim.get_board_descr(board_id)
        rows = list(BoardShim.get_eeg_channels(board_id))
        sfreq = float(BoardShim.get_sampling_rate(board_id))
        ts_row = int(BoardShim.get_timestamp_channel(board_id))
    except BrainFlowError as exc:
        raise SourceError(f"BrainFlow board {board_id}: {exc}") from None
    if not rows:
        raise SourceError(f"BrainFlow board {board_id} has no EEG channels")
    try:
        names = list(BoardShim.get_eeg_names(board_id))
    except BrainFlowError:
        names = []
    if len(names) != len(rows) or len(set(names)) != len(names):
        log.warning("board %s has no usable EEG names, using EEG<i>", descr.get("name", board_id))
        names = [f"EEG{i + 1}" for i in range(len(rows))]
    marker = descr.get("marker_channel")
    return BoardLayout(board_id, str(descr.get("name", board_id)), sfreq, rows, names, ts_row,
                       int(marker) if marker is not None else None)


def brainflow_stream_info(layout: BoardLayout, stream: str, subject: str = "") -> StreamInfo:
    """The wire description of a bridged board (float32 microvolts)."""
    return make_stream_info(
        stream, layout.eeg_names, layout.sfreq, dtype="float32", units="uV",
        source=f"brainflow:{layout.name}", subject=subject,
    )


def marker_label(value: float, mapping: Mapping[str, str]) -> str:
    """Label of a BrainFlow marker value: mapped (``"1"`` -> ``"left"``) or the number itself."""
    key = f"{value:g}"
    return mapping.get(key, key)


def run_brainflow_bridge(
    session: zenoh.Session,
    prefix: str,
    stream: str,
    board_id: int = int(BoardIds.SYNTHETIC_BOARD.value),
    params: BrainFlowInputParams | None = None,
    *,
    chunk: int = 16,
    duration: float | None = None,
    stop: threading.Event | None = None,
    ready: threading.Event | None = None,
    marker_map: Mapping[str, str] | None = None,
    subject: str = "",
    poll_s: float = 0.004,
    on_board: Callable[[BoardShim], None] | None = None,
    on_publisher: Callable[[StreamPublisher], None] | None = None,
) -> BridgeStats:
    """Stream a BrainFlow board to Zenoh until ``stop`` or ``duration`` (blocking).

    Parameters
    ----------
    session : zenoh.Session
        Open session (kept open).
    prefix, stream : str
        Keys ``<prefix>/<stream>/{info,eeg,markers}``.
    board_id : int
        BrainFlow board id; the SYNTHETIC board (250 Hz, 16 EEG channels) by default.
    params : BrainFlowInputParams, optional
        Connection parameters (serial port, IP, MAC, file...).
    chunk : int
        Samples per published chunk; the rest is flushed at the end.
    duration : float, optional
        Seconds to run; until ``stop`` by default.
    stop, ready : threading.Event, optional
        Ends the bridge / is set once the board streams and the publisher is declared.
    marker_map : dict, optional
        Marker value as text (``"1"``) -> label; default ``1=left, 2=right, 3=rest``.
    subject : str
        Subject field of the description.
    poll_s : float
        Interval between reads of the board's ring buffer.
    on_board, on_publisher : callable, optional
        Called with the started board / declared publisher (e.g. to insert markers).

    Returns
    -------
    BridgeStats

    Raises
    ------
    SourceError
        The board cannot be described, prepared or started.
    """
    layout = board_layout(board_id)
    mapping = dict(marker_map) if marker_map is not None else {"1": "left", "2": "right", "3": "rest"}
    board = OwnedBoard(board_id, params or BrainFlowInputParams())
    try:
        board.prepare_session()
        board.start_stream(45000)
    except BrainFlowError as exc:
        board.release_session()
        if exc.exit_code == BrainFlowExitCodes.ANOTHER_BOARD_IS_CREATED_ERROR.value:
            raise SourceError(
                f"BrainFlow board {layout.name} with these connection parameters is already "
                "streaming in this process (one bridge per board)"
            ) from None
        raise SourceError(f"BrainFlow board {layout.name}: {exc}") from None
    waiting: list[tuple[str, float, int]] = []  # markers whose sample is not yet published

    def started(publisher: StreamPublisher) -> None:
        if on_board:
            on_board(board)
        if on_publisher:
            on_publisher(publisher)

    def read(first: int) -> Poll | None:
        data = board.get_board_data()  # takes everything buffered so far
        if not data.shape[1]:
            return None
        if layout.marker_row is not None:
            for k in np.flatnonzero(data[layout.marker_row]):
                label = marker_label(float(data[layout.marker_row, k]), mapping)
                waiting.append((label, float(data[layout.timestamp_row, k]), first + int(k)))
        return data[layout.eeg_rows].T, data[layout.timestamp_row]

    def release_markers(publisher: StreamPublisher) -> int:
        # A marker goes out once its sample is in a published chunk, so a receiver has it.
        sent = 0
        while waiting and waiting[0][2] < publisher.seq:
            publisher.marker(*waiting.pop(0))
            sent += 1
        return sent

    def flush_markers(publisher: StreamPublisher) -> int:
        for marker in waiting:
            publisher.marker(*marker)
        return len(waiting)

    try:
        # get_board_data empties the ring buffer: polling again at once would return ~nothing.
        return run_bridge(
            session, prefix, brainflow_stream_info(layout, stream, subject), read,
            chunk=chunk, poll_s=poll_s, sleep_after_data=True, duration=duration, stop=stop,
            ready=ready, on_start=started, after_read=release_markers, at_end=flush_markers,
        )
    finally:
        try:
            board.stop_stream()
        finally:
            board.release_session()
