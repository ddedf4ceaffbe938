"""The core import stays light: no torch._dynamo (1+ s) and no robotics packages."""

import subprocess
import sys


def test_import_freqattn_loads_neither_dynamo_nor_robotics_packages():
    code = ("import sys, freqattn; from freqattn import FEEMA; FEEMA(512); "
            "print(sorted(m for m in ('torch._dynamo', 'mujoco', 'sim_tasks', 'fewt_policy', 'timm', 'h5py') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120)
    assert out.stdout.strip() == "[]", out.stdout
