"""Each generic kernel that Python and the kernels both call is compiled once: for refs.

Loading a linkage config and running its KSM call the kinematics and statics from
Python (through ``core.model.linkage.entry``) and from the kernels; a kernel
compiled for the NamedTuples by value as well would be compiled twice. Probed in a
fresh process, which compiles (or loads from the cache) only what it calls.
"""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

PROBE = """
import json
import numpy as np
from core.linkage_config import load_linkage_config
from core.model.linkage import api, entry, kinematics, statics
cfg = load_linkage_config("configs/paper-linkage.yaml")
cl = cfg.mechanisms["a"]
rows = api.ksm_rows(cl.linkage, cl.q_closed, cl.mode_sign, cfg.sweep.grid()[:3])
kernels = {"pose": kinematics.pose, "closure_residual": kinematics.closure_residual,
           "configure": kinematics.configure, "derivatives": kinematics.derivatives,
           "statics_into": statics.statics_into}
print(json.dumps({name: [str(sig) for sig in k.signatures] for name, k in kernels.items()}))
print(json.dumps({name: len(getattr(entry, name).signatures) for name in ("pose", "configure", "statics_into")}))
"""


def test_kinematics_and_statics_compile_for_refs_only():
    env = {**os.environ, "FINGER_KERNELS": "compiled"}
    done = subprocess.run([sys.executable, "-c", PROBE], cwd=ROOT, env=env, capture_output=True,
                          text=True, check=True)
    *_, kernels, entries = done.stdout.splitlines()
    # A kernel loaded from the cache as part of its caller has no signature of its own;
    # one that Python called by value would have that one.
    for name, signatures in json.loads(kernels).items():
        assert all(sig.startswith("(ArraysRef(") for sig in signatures), (name, signatures)
    assert json.loads(entries) == {"pose": 1, "configure": 1, "statics_into": 1}


def test_entry_gives_the_by_value_kernels_numbers():
    """``entry.configure`` / ``entry.statics_into`` leave every array of the Work as the
    kernels called by value do, to the bit (other tests call those: they are compiled)."""
    from core.linkage_config import load_linkage_config
    from core.model.linkage import api, entry, kinematics, statics

    cfg = load_linkage_config(ROOT / "configs" / "three-phalanx.yaml")
    cl = cfg.mechanisms["stick"]
    lk = cl.linkage
    psi = cl.q_closed[lk.psi_idx] + 0.05
    works = []
    for configure, statics_into in ((entry.configure, entry.statics_into),
                                    (kinematics.configure, statics.statics_into)):
        wk = api.start_work(lk, cl.q_closed, [1, 0, 0])
        assert configure(lk, wk, psi.copy(), cl.mode_sign)
        V = statics_into(lk, wk, 0.3, True)
        works.append([V, *(np.array(a, copy=True) for a in wk)])
    for a, b in zip(*works):
        assert np.array_equal(a, b, equal_nan=True)
