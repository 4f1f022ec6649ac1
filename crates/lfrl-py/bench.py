"""Stepping speed from Python: lfrl's environments beside a plain numpy port of stage 2 (env2).

    python crates/lfrl-py/bench.py [--seconds S] [--json]

Every environment runs the same loop: a random policy (actions drawn up front from a seeded
numpy generator, so the policy costs the same for all), ``step``, and ``reset()`` when an
episode ends (the vector environment resets itself, in Gymnasium's next-step mode). Reported:
environment steps per second, and each one's ratio to the numpy port's.
"""

import argparse
import json
import math
import os
import time

import gymnasium as gym
import numpy as np
from gymnasium import spaces

import lfrl

TAU = 2 * math.pi


class NumpyStage2(gym.Env):
    """ROBOTIS stage 2 in numpy, written the way the Python ports are: a 4 x 4 m square (inner
    faces at +-1.85 m) with four cylinders (r 0.15 m at (+-0.6, +-0.6)), 24 beams over 2 pi
    ray-cast at once against the 16 box edges and the 4 circles, 0.15 m/s forward, five turn
    rates, 5 Hz, ROBOTIS' rewards (heading shaping, collision -150, goal +200, the goal redrawn
    from stage 2's grid rule), 500-step episodes."""

    metadata = {"render_modes": []}

    def __init__(self):
        self.observation_space = spaces.Box(0.0, np.inf, shape=(28,), dtype=np.float32)
        self.action_space = spaces.Discrete(5)
        self.angular = np.array([1.5, 0.75, 0.0, -0.75, -1.5])
        self.beam_angles = np.arange(24) * TAU / 23
        boxes = [((0.0, 1.925), (4.0, 0.15)), ((0.0, -1.925), (4.0, 0.15)), ((1.925, 0.0), (0.15, 4.0)), ((-1.925, 0.0), (0.15, 4.0))]
        starts, ends = [], []
        for (cx, cy), (w, h) in boxes:
            corners = np.array([[cx - w / 2, cy - h / 2], [cx + w / 2, cy - h / 2], [cx + w / 2, cy + h / 2], [cx - w / 2, cy + h / 2]])
            starts.append(corners)
            ends.append(np.roll(corners, -1, axis=0))
        self.seg_a = np.concatenate(starts)  # (16, 2)
        self.seg_d = np.concatenate(ends) - self.seg_a
        self.circles = np.array([[-0.6, -0.6], [-0.6, 0.6], [0.6, -0.6], [0.6, 0.6]])
        self.radius = 0.15
        grid = np.round(np.arange(-1.2, 1.2001, 0.1), 2)
        points = np.array([(x, y) for x in grid for y in grid])
        centres = np.array([[0.6, 0.6], [0.6, -0.6], [-0.6, 0.6], [-0.6, -0.6], [0.0, 0.0]])
        inside = (np.abs(points[:, None, :] - centres[None, :, :]) < 0.4).all(axis=2).any(axis=1)
        self.goal_points = points[~inside]
        self.rng = np.random.default_rng(0)

    def scan(self):
        x, y, yaw = self.pose
        ox, oy = x - 0.032 * math.cos(yaw), y - 0.032 * math.sin(yaw)
        angles = yaw + self.beam_angles
        dx, dy = np.cos(angles), np.sin(angles)
        # Rays against segments: solve o + t d = a + s e for t >= 0, 0 <= s <= 1.
        ax, ay = self.seg_a[:, 0] - ox, self.seg_a[:, 1] - oy
        ex, ey = self.seg_d[:, 0], self.seg_d[:, 1]
        denom = dx[:, None] * ey[None, :] - dy[:, None] * ex[None, :]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (ax[None, :] * ey[None, :] - ay[None, :] * ex[None, :]) / denom
            s = (ax[None, :] * dy[:, None] - ay[None, :] * dx[:, None]) / denom
        hit = (np.abs(denom) > 1e-12) & (t >= 0) & (s >= 0) & (s <= 1)
        seg_t = np.where(hit, t, np.inf).min(axis=1)
        # Rays against circles.
        cx, cy = self.circles[:, 0] - ox, self.circles[:, 1] - oy
        b = dx[:, None] * cx[None, :] + dy[:, None] * cy[None, :]
        c = cx * cx + cy * cy - self.radius**2
        disc = b * b - c[None, :]
        root = b - np.sqrt(np.maximum(disc, 0.0))
        circ_t = np.where((disc >= 0) & (root >= 0), root, np.inf).min(axis=1)
        return np.minimum(np.minimum(seg_t, circ_t), 3.5)

    def sense(self):
        ranges = self.scan()
        x, y, yaw = self.pose
        gx, gy = self.goal
        heading = math.atan2(gy - y, gx - x) - yaw
        heading = (heading + math.pi) % TAU - math.pi
        self.heading = round(heading, 2)
        self.distance = round(math.hypot(gx - x, gy - y), 2)
        self.min_range = round(float(ranges.min()), 2)
        index = int(ranges.argmin())
        self.obs = np.concatenate([ranges, [self.heading, self.distance, self.min_range, index]]).astype(np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if seed is not None:
            self.rng = np.random.default_rng(seed)
            self.goal = (0.6, 0.0)
        self.pose = (0.0, 0.0, 0.0)
        self.steps = 0
        self.sense()
        self.goal_distance = self.distance
        return self.obs, {}

    def step(self, action):
        x, y, yaw = self.pose
        w = self.angular[action]
        if w == 0.0:
            x, y = x + 0.03 * math.cos(yaw), y + 0.03 * math.sin(yaw)
        else:
            r = 0.15 / w
            new_yaw = yaw + w * 0.2
            x, y = x + r * (math.sin(new_yaw) - math.sin(yaw)), y - r * (math.cos(new_yaw) - math.cos(yaw))
            yaw = (new_yaw + math.pi) % TAU - math.pi
        self.pose = (x, y, yaw)
        self.steps += 1
        self.sense()
        collision = self.min_range < 0.13
        goal_reached = self.distance < 0.2
        angle = -math.pi / 4 + self.heading + math.pi / 8 * action + math.pi / 2
        shaping = 1 - 4 * abs(0.5 - math.modf(0.25 + (0.5 * angle) % TAU / math.pi)[0])
        reward = round(shaping * 5, 2) * 2 ** (self.distance / max(self.goal_distance, 0.01))
        if collision:
            reward = -150.0
        if goal_reached:
            reward = 200.0
            far = np.hypot(*(self.goal_points - np.array(self.goal)).T) >= 1.0
            candidates = self.goal_points[far]
            self.goal = tuple(candidates[self.rng.integers(len(candidates))])
            self.sense()
            self.goal_distance = self.distance
        truncated = not collision and self.steps >= 500
        return self.obs, reward, collision, truncated, {"goal_reached": goal_reached}


def single_loop(env, seconds):
    """Steps/s of one environment with the random policy."""
    actions = np.random.default_rng(1).integers(0, 5, size=1 << 16).tolist()
    env.reset(seed=0)
    steps, start = 0, time.perf_counter()
    while True:
        for _ in range(1000):
            _, _, terminated, truncated, _ = env.step(actions[steps & 0xFFFF])
            steps += 1
            if terminated or truncated:
                env.reset()
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            return steps / elapsed


def vector_loop(env, seconds):
    """Environment steps/s of a vector environment (num_envs per call) with the random policy."""
    actions = np.random.default_rng(1).integers(0, 5, size=(256, env.num_envs))
    env.reset(seed=0)
    calls, start = 0, time.perf_counter()
    while True:
        for _ in range(100):
            env.step(actions[calls & 0xFF])
            calls += 1
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            return calls * env.num_envs / elapsed


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0, help="time per measurement (default 3)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    args = parser.parse_args()
    rows = [
        ("numpy stage 2 (this script's port), 1 env", single_loop(NumpyStage2(), args.seconds)),
        ("lfrl.make('env2'), 1 env", single_loop(lfrl.make("env2"), args.seconds)),
        ("gymnasium.make('lfrl/env2-v0') (checker + order wrappers), 1 env", single_loop(gym.make("lfrl/env2-v0"), args.seconds)),
        ("lfrl.VectorEnv('env2', num_envs=64, num_threads=1)", vector_loop(lfrl.VectorEnv("env2", 64, num_threads=1), args.seconds)),
        ("lfrl.VectorEnv('env2', num_envs=64) (one thread per core)", vector_loop(lfrl.VectorEnv("env2", 64), args.seconds)),
    ]
    base = rows[0][1]
    if args.json:
        print(json.dumps({"cores": os.cpu_count(), "rows": [{"env": n, "steps_per_s": round(v), "ratio": round(v / base, 1)} for n, v in rows]}))
        return
    print(f"{'environment':<68} {'steps/s':>10} {'x numpy':>8}   ({os.cpu_count()} cores, {args.seconds:g} s each)")
    for name, value in rows:
        print(f"{name:<68} {value:>10,.0f} {value / base:>8.1f}")


if __name__ == "__main__":
    main()
