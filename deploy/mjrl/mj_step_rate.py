"""Bare simulation speed of the venv's MuJoCo on an Adroit model, measured like `soil bench
cluster`'s "bare mj_step" row (one thread, random actions in the control range, 5 mj_step per
env step, a reset every 200 env steps), so that the two MuJoCo versions compare in one sitting.
    python mj_step_rate.py assets/adroit_hand/adroit_door.xml [ENV_STEPS]"""

import sys
import time

import mujoco
import numpy as np

model = mujoco.MjModel.from_xml_path(sys.argv[1])
data = mujoco.MjData(model)
n = int(sys.argv[2]) if len(sys.argv) > 2 else 4000
rng = np.random.default_rng(0)
lo, hi = model.actuator_ctrlrange.T
start = time.perf_counter()
for i in range(n):
    if i % 200 == 0:
        mujoco.mj_resetData(model, data)
    data.ctrl[:] = rng.uniform(lo, hi)
    for _ in range(5):
        mujoco.mj_step(model, data)
rate = n / (time.perf_counter() - start)
print(f"mujoco {mujoco.__version__}: {rate:.0f} env steps/s")
