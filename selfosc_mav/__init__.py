"""selfosc-mav: relay (self-oscillation) identification and I-PD autotuning for underwater vehicles."""

__version__ = "0.1.0"
