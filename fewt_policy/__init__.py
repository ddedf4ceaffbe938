"""fewt_policy: ACT's CVAE transformer and FEWT, built from freqattn blocks."""

from .configuration_fewt import FEWTConfig
from .modeling_fewt import FEWT, FEWTPolicy, InferenceGraph, TemporalEnsembler
from .presets import PRESETS, SCALES, Scale, make_config, make_policy

__all__ = ["FEWT", "FEWTConfig", "FEWTPolicy", "InferenceGraph", "PRESETS", "SCALES", "Scale", "TemporalEnsembler",
           "make_config", "make_policy"]
