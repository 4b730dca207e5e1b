"""Streaming DSP with state: resampling, causal band-pass, derivative. Pure numpy/scipy."""

from daemon.core.dsp.bandpass import StreamingBandpass, design_bandpass
from daemon.core.dsp.chain import SignalChain
from daemon.core.dsp.derivative import StreamingDerivative
from daemon.core.dsp.resample import StreamingResampler, rational_ratio

__all__ = [
    "SignalChain",
    "StreamingBandpass",
    "StreamingDerivative",
    "StreamingResampler",
    "design_bandpass",
    "rational_ratio",
]
