"""Streaming DSP with state: resampling, causal band-pass, derivative. Pure numpy/scipy."""

from daemon.dsp.bandpass import StreamingBandpass, design_bandpass
from daemon.dsp.chain import SignalChain
from daemon.dsp.derivative import StreamingDerivative
from daemon.dsp.resample import StreamingResampler, rational_ratio

__all__ = [
    "SignalChain",
    "StreamingBandpass",
    "StreamingDerivative",
    "StreamingResampler",
    "design_bandpass",
    "rational_ratio",
]
