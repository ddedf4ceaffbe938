"""Cost analysis for any torch model that uses freqattn blocks (needs the ``analysis`` extra)."""

from .flops import FlopReport, count_flops, count_params

__all__ = ["FlopReport", "count_flops", "count_params"]
