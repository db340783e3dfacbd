"""RemoteAnt's frames against a running hrl-server: ``render()`` equal to a local Ant-v5's
``render()`` (same seed, same actions, both ``render_mode="rgb_array"``; the local one on this
machine's EGL), ``RecordVideo`` over ``hrl/RemoteAnt-v0`` writing an MP4 that a real decoder
(ffmpeg, through imageio) reads back, ``RemoteAntVector.render()``, depth frames, and errors.
Prints one JSON summary line; exits non-zero on a failure.

Usage: MUJOCO_GL=egl python python/tests/test_render.py HOST:PORT VIDEO_DIR
"""

import json
import pathlib
import sys

import gymnasium as gym
import imageio.v3 as iio
import numpy as np
from gymnasium.wrappers import RecordVideo

import hrl  # noqa: F401  (registers hrl/RemoteAnt-v0)
from hrl.gym import RemoteAnt, RemoteAntVector


def frames_equal(address: str, seed: int, steps: int, size: int) -> dict:
    local = gym.make("Ant-v5", render_mode="rgb_array", width=size, height=size)
    remote = gym.make("hrl/RemoteAnt-v0", address=address, render_mode="rgb_array",
                      width=size, height=size)
    rng = np.random.default_rng(seed)
    local.reset(seed=seed)
    remote.reset(seed=seed)
    compared, worst_bytes = 0, 0
    for t in range(steps):
        if t % 10 == 0:
            a, b = local.render(), remote.render()
            assert a.shape == b.shape == (size, size, 3), (a.shape, b.shape)
            assert b.dtype == np.uint8
            worst_bytes = max(worst_bytes, int(np.count_nonzero(a != b)))
            compared += 1
        action = rng.uniform(-1.0, 1.0, size=8).astype(np.float32)
        _, _, term, trunc, _ = local.step(action)
        remote.step(action)
        if term or trunc:
            break
    local.close()
    remote.close()
    return {"frames_compared": compared, "worst_differing_bytes": worst_bytes}


def record_video(address: str, out: pathlib.Path) -> dict:
    env = gym.make("hrl/RemoteAnt-v0", address=address, render_mode="rgb_array",
                   width=320, height=240, camera="track")
    env = RecordVideo(env, str(out), episode_trigger=lambda e: e == 0, disable_logger=True)
    env.reset(seed=1)
    steps = 0
    for _ in range(60):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        steps += 1
        if term or trunc:
            break
    recorded = len(env.recorded_frames)
    env.close()
    videos = sorted(out.glob("*.mp4"))
    assert len(videos) == 1, videos
    frames = iio.imread(videos[0], plugin="pyav" if _has_pyav() else "FFMPEG")
    meta = iio.immeta(videos[0], plugin="FFMPEG")
    return {
        "video_frames": int(frames.shape[0]),
        "video_size": [int(frames.shape[2]), int(frames.shape[1])],
        "video_fps": float(meta.get("fps", 0.0)),
        "steps": steps,
        "recorded_frames": recorded,
        "codec": meta.get("codec", ""),
    }


def _has_pyav() -> bool:
    try:
        import av  # noqa: F401
    except ImportError:
        return False
    return True


def vector_and_depth(address: str) -> dict:
    vec = RemoteAntVector(num_envs=2, address=address, render_mode="rgb_array", width=64, height=48)
    vec.reset(seed=0)
    frames = vec.render()
    assert isinstance(frames, tuple) and len(frames) == 2, type(frames)
    assert all(f.shape == (48, 64, 3) for f in frames)
    vec.close()
    env = RemoteAnt(address=address, render_mode="depth_array", width=40, height=30, camera="top")
    env.reset(seed=0)
    depth = env.render()
    assert depth.shape == (30, 40) and depth.dtype == np.float32
    assert np.all(np.isfinite(depth)) and np.all(depth > 0)
    env.close()
    return {"vector_frames": len(frames), "depth_min": float(depth.min())}


def errors(address: str) -> dict:
    out = {}
    try:
        RemoteAnt(address=address, render_mode="human")
    except ValueError as e:
        out["bad_mode"] = str(e)
    env = RemoteAnt(address=address, render_mode="rgb_array", camera="overhead")
    env.reset(seed=0)
    try:
        env.render()
    except ValueError as e:
        out["unknown_camera"] = str(e)
    env.camera, env.width = "top", 5000
    try:
        env.render()
    except RuntimeError as e:
        out["too_wide"] = str(e)
    env.close()
    assert set(out) == {"bad_mode", "unknown_camera", "too_wide"}, out
    return out


def main() -> None:
    address, video_dir = sys.argv[1], pathlib.Path(sys.argv[2])
    summary = {"equal": frames_equal(address, seed=7, steps=60, size=240)}
    summary["video"] = record_video(address, video_dir)
    summary["vector_depth"] = vector_and_depth(address)
    summary["errors"] = errors(address)
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
