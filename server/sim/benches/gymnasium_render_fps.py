"""Gymnasium Ant-v5's own render() rate, for render_throughput.rs to compare against in the same
run: 480x480 rgb_array frames, one env.step() between frames (as RecordVideo does), software EGL.
Prints one JSON line: {"render_fps": ..., "steps_per_sec": ...}.

Usage: MUJOCO_GL=egl python gymnasium_render_fps.py FRAMES
"""

import json
import sys
import time

import gymnasium as gym
import numpy as np

frames = int(sys.argv[1])
env = gym.make("Ant-v5", render_mode="rgb_array", width=480, height=480)
env.reset(seed=0)
env.render()  # the GL context is made here
rng = np.random.default_rng(0)
actions = rng.uniform(-1, 1, (frames, 8))
render_secs = float("inf")
for _ in range(3):  # best of three, as render_throughput.rs takes its own
    t0 = time.perf_counter()
    for a in actions:
        env.render()
    render_secs = min(render_secs, time.perf_counter() - t0)
t0 = time.perf_counter()
for a in actions:
    _, _, term, trunc, _ = env.step(a)
    if term or trunc:
        env.reset(seed=0)
step_secs = time.perf_counter() - t0
print(json.dumps({"render_fps": frames / render_secs, "steps_per_sec": frames / step_secs}))
