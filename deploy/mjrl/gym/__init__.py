"""Old gym's API (reset -> obs, step -> 4-tuple, seed) over gymnasium's Adroit v1 tasks, so that
mjrl at 3871d93 runs unmodified: issue 18's same-sitting reference for soil's NPG iteration.
Only what mjrl touches is provided."""

import gymnasium
import gymnasium_robotics

gymnasium.register_envs(gymnasium_robotics)

# hand_dapg's v0 names -> gymnasium-robotics' v1 ids (same observations, actions and horizon).
IDS = {
    "door-v0": "AdroitHandDoor-v1",
    "pen-v0": "AdroitHandPen-v1",
    "relocate-v0": "AdroitHandRelocate-v1",
    "hammer-v0": "AdroitHandHammer-v1",
}

# adroit-tasks.md §1.8: an episode succeeds with more than N goal steps.
GOAL_STEPS = {"door-v0": 25, "pen-v0": 20, "relocate-v0": 25, "hammer-v0": 25}


class Env:
    """Base class mjrl's `isinstance(env, gym.Env)` check looks for."""


class _Spec:
    def __init__(self, id, max_episode_steps):
        self.id = id
        self.max_episode_steps = max_episode_steps


class OldApi(Env):
    def __init__(self, name):
        self._env = gymnasium.make(IDS[name])
        self.spec = _Spec(name, self._env.spec.max_episode_steps)
        self.action_space = self._env.action_space
        self.observation_space = self._env.observation_space
        self._seed = None
        self._obs = None
        # mjrl reaches the unwrapped env as `env.env` (old gym's TimeLimit wrapper) for
        # `get_obs` and `evaluate_success`: this object is its own unwrapped env.
        self.env = self
        self._goal_steps = GOAL_STEPS[name]

    def seed(self, seed=None):
        # Old gym seeded the RNG once; gymnasium takes the seed at the next reset.
        self._seed = seed

    def reset(self):
        self._obs, _ = self._env.reset(seed=self._seed)
        self._seed = None
        return self._obs

    def step(self, action):
        self._obs, reward, terminated, _truncated, info = self._env.step(action)
        return self._obs, reward, terminated, info

    def get_obs(self):
        return self._obs

    def evaluate_success(self, paths, logger=None):
        # hand_dapg's v0 rule: more than N steps with the goal achieved (adroit-tasks.md §1.8),
        # read from gymnasium's per-step `success`.
        n = sum(1 for p in paths if sum(p["env_infos"]["success"]) > self._goal_steps)
        rate = 100.0 * n / len(paths)
        if logger is not None:
            logger.log_kv("success_rate", rate)
        return rate


def make(name):
    return OldApi(name)
