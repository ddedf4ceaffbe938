"""fewt_policy: ACT's CVAE transformer and FEWT, built from freqattn blocks."""

__all__: list[str] = []
