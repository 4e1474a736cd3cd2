"""A tiny pixel landing task for CI-sized agent tests (not the real LandingEnv).

Same interface as mavland/Landing-v0: Discrete(9) actions with the real action table, uint8
observations of 4 stacked frames in mavland's (frame_stack*C, H, W) layout, reward eq. (8)
(MAX_R = alpha = beta = 1), -10 when the marker leaves the view, -5 outside the low box,
`info["outcome"]` / `info["touchdown_error_m"]`. One step moves 0.15 m per axis and descends
0.1 m, so an episode is 18 steps; a per-episode drift of up to 0.06 m/step must be corrected.
Rendering is a 36x36 grey view of a square marker. ~20k steps/s.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np

from mavland.actions import action_table

ENV_ID = "test_agent_synthetic_env:mavland_test/SyntheticLanding-v0"
_TABLE = np.array(action_table(), dtype=np.float64)


class SyntheticLanding(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, preset: str = "randomized", size: int = 36, frame_stack: int = 4, max_steps: int = 40):
        self.preset = preset
        self.size = size
        self.frame_stack = frame_stack
        self.max_steps = max_steps
        self.observation_space = gym.spaces.Box(0, 255, (frame_stack, size, size), np.uint8)
        self.action_space = gym.spaces.Discrete(9)
        self.init_z = 2.0
        self.tan = math.tan(math.radians(30))

    def _frame(self) -> np.ndarray:
        s = self.size
        half = self.z * self.tan  # half ground footprint, m
        img = np.full((s, s), 40, np.uint8)
        img[::3, ::2] = 70  # some texture
        m = 0.25 / half * s / 2  # marker half-size in px
        cx = (-self.pos[1] / half + 1) * s / 2  # image right = body +y; marker at origin
        cy = (self.pos[0] / half + 1) * s / 2  # image up = body +x
        y0, y1 = int(max(0, cy - m)), int(min(s, math.ceil(cy + m)))
        x0, x1 = int(max(0, cx - m)), int(min(s, math.ceil(cx + m)))
        if y1 > y0 and x1 > x0:
            img[y0:y1, x0:x1] = 220
        return img

    def _marker_in_view(self) -> bool:
        half = self.z * self.tan
        return abs(self.pos[0]) < half and abs(self.pos[1]) < half

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        r = 0.5 if self.preset == "randomized" else 0.0
        self.pos = (self.np_random.uniform(-r, r, 2) if r else np.array([0.4, -0.3])).astype(np.float64)
        self.drift = self.np_random.uniform(-0.06, 0.06, 2)
        self.z = self.init_z
        self.steps = 0
        f = self._frame()
        self.stack = np.repeat(f[None], self.frame_stack, axis=0)
        return self.stack.copy(), {"outcome": None}

    def step(self, action):
        self.pos = self.pos + _TABLE[int(action)] + self.drift
        self.z -= 0.1
        self.steps += 1
        d = float(np.hypot(*self.pos))
        info = {"outcome": None, "distance_m": d}
        terminated = truncated = False
        reward = self.z / self.init_z - d
        if not self._marker_in_view() and self.z > 0.53:
            reward, terminated, info["outcome"] = -10.0, True, "marker_lost"
        elif self.z <= 0.53 and max(abs(self.pos[0]), abs(self.pos[1])) > 0.3:
            reward, terminated, info["outcome"] = -5.0, True, "left_cube"
        elif self.z <= 0.2 + 1e-9:
            terminated, info["outcome"], info["touchdown_error_m"] = True, "landed", d
        elif self.steps >= self.max_steps:
            truncated, info["outcome"] = True, "timeout"
        self.stack = np.concatenate([self.stack[1:], self._frame()[None]], axis=0)
        return self.stack.copy(), float(reward), terminated, truncated, info


if "mavland_test/SyntheticLanding-v0" not in gym.registry:
    gym.register("mavland_test/SyntheticLanding-v0", entry_point=SyntheticLanding)


def test_synthetic_env_shapes_and_outcomes():
    env = SyntheticLanding()
    obs, _ = env.reset(seed=0)
    assert obs.shape == (4, 36, 36) and obs.dtype == np.uint8
    outcomes = set()
    rng = np.random.default_rng(0)
    for ep in range(30):
        env.reset(seed=ep)
        done = False
        while not done:
            obs, r, term, trunc, info = env.step(int(rng.integers(9)))
            done = term or trunc
        outcomes.add(info["outcome"])
    assert outcomes <= {"landed", "marker_lost", "left_cube", "timeout"} and len(outcomes) >= 2
