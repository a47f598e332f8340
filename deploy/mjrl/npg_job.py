"""hand_dapg's NPG job (its dapg.txt settings, no demos) through mjrl's own train_agent, with the
wall time of every iteration (train step + evaluation) written as JSON lines.
    python npg_job.py --env door-v0 --iterations 4 --out DIR"""

import argparse
import json
import os
import sys
import time
import types

# mjrl's package __init__ imports its own example envs (point mass, swimmer, ...), which need
# mujoco_py and old gym; the Adroit job uses none of them, so that module is left empty.
sys.modules["mjrl.envs"] = types.ModuleType("mjrl.envs")

from mjrl.algos.npg_cg import NPG
from mjrl.baselines.mlp_baseline import MLPBaseline
from mjrl.policies.gaussian_mlp import MLP
from mjrl.utils.gym_env import GymEnv
from mjrl.utils.train_agent import train_agent

p = argparse.ArgumentParser()
p.add_argument("--env", default="door-v0")
p.add_argument("--iterations", type=int, default=4)
p.add_argument("--num-cpu", type=int, default=2)
p.add_argument("--num-traj", type=int, default=200)
p.add_argument("--eval-rollouts", type=int, default=25)
p.add_argument("--out", required=True)
a = p.parse_args()
os.makedirs(a.out, exist_ok=True)

# hand_dapg/dapg/examples/dapg.txt, with the NPG job script's construction.
SEED = 123
e = GymEnv(a.env)
policy = MLP(e.spec, hidden_sizes=(32, 32), seed=SEED)
baseline = MLPBaseline(e.spec, reg_coef=1e-3, batch_size=64, epochs=2, learn_rate=1e-3)
agent = NPG(e, policy, baseline, normalized_step_size=0.05, seed=SEED, save_logs=True)

# An iteration is one train_step and its evaluation rollouts: time between train_step starts.
starts = []
train_step = agent.train_step


def timed_train_step(*args, **kw):
    starts.append(time.perf_counter())
    return train_step(*args, **kw)


agent.train_step = timed_train_step
train_agent(job_name=os.path.join(a.out, "job"), agent=agent, seed=SEED, niter=a.iterations,
            gamma=0.995, gae_lambda=0.97, num_cpu=a.num_cpu, sample_mode="trajectories",
            num_traj=a.num_traj, save_freq=25, evaluation_rollouts=a.eval_rollouts)
starts.append(time.perf_counter())
log = agent.logger.log
with open(os.path.join(a.out, "iterations.jsonl"), "w") as f:
    for i in range(a.iterations):
        row = {"iteration": i, "wall_s": starts[i + 1] - starts[i]}
        for k in ("time_sampling", "time_npg", "time_vf", "eval_score", "stoc_pol_mean"):
            if k in log and len(log[k]) > i:
                row[k] = float(log[k][i])
        f.write(json.dumps(row) + "\n")
        print(json.dumps(row))
