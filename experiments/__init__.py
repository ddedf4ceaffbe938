"""Studies: multi-run experiments that train, roll out and report, resumably across sessions and machines.

Each study writes one small JSON file per finished unit (committed under ``docs/results/``) and skips
what exists, so it can span sessions and machines; runs and data are local and can be rebuilt.

- :mod:`experiments.comparison`: ``act`` vs ``fe_ema_act`` vs ``fewt`` with the ``cpu`` recipe,
  five or more training seeds, each with its own demonstrations, on the test seeds.
"""
