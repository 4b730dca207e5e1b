"""EEG sources: each publishes one stream in wire v1 through :mod:`adapters.sources.publisher`.

synthetic (embedded default), replay (recordings, EEGMMIDB), lsl (Lab Streaming Layer),
brainflow_source (BrainFlow boards); ``*_app`` modules are the ``intentd`` subcommands.
"""
