"""hrl/AntMaze_*-v5 against Gymnasium-Robotics' own AntMaze (gymnasium_robotics from PyPI):
the same maps, and with the same seeds, actions and reset options the same observations,
rewards, terminated, truncated and info (``success`` included), through episode limits,
goals reached, tasks that end and targets that move. Also HER's vectorised compute_reward and
Gymnasium's env checker. Prints one JSON summary line; exits non-zero on a failure.

Usage: python python/tests/test_antmaze.py HOST:PORT   (with python/ on sys.path or hrl installed)
"""

import json
import sys
import warnings

import gymnasium as gym
import gymnasium_robotics
import numpy as np
from gymnasium.utils.env_checker import check_env
from gymnasium_robotics.envs.maze import maps as gr_maps

import hrl  # noqa: F401  (registers hrl/AntMaze_*-v5)
from hrl.maze import MAPS

gym.register_envs(gymnasium_robotics)

GR_MAP_NAMES = {
    "UMaze": "U_MAZE", "Open": "OPEN", "Open_Diverse_G": "OPEN_DIVERSE_G",
    "Open_Diverse_GR": "OPEN_DIVERSE_GR", "Medium": "MEDIUM_MAZE",
    "Medium_Diverse_G": "MEDIUM_MAZE_DIVERSE_G", "Medium_Diverse_GR": "MEDIUM_MAZE_DIVERSE_GR",
    "Large": "LARGE_MAZE", "Large_Diverse_G": "LARGE_MAZE_DIVERSE_G",
    "Large_Diverse_GR": "LARGE_MAZE_DIVERSE_GR",
}


class Worst:
    """The largest differences seen, and how often each path was taken."""

    def __init__(self):
        self.diff = {"obs": 0.0, "reward": 0.0, "info": 0.0}
        self.info_key = None
        self.counts = {"steps": 0, "truncations": 0, "terminations": 0, "successes": 0,
                       "goal_moves": 0}

    def obs(self, local: dict, remote: dict, where: str):
        assert set(local) == set(remote), f"{where}: keys {sorted(remote)}, not {sorted(local)}"
        for k in local:
            assert local[k].shape == remote[k].shape, f"{where}: {k} shape {remote[k].shape}"
            self.diff["obs"] = max(self.diff["obs"], float(np.max(np.abs(local[k] - remote[k]))))

    def info(self, local: dict, remote: dict, where: str):
        assert set(local) == set(remote), (
            f"{where}: info keys {sorted(remote)}, Gymnasium-Robotics has {sorted(local)}")
        assert local["success"] == remote["success"], f"{where}: success {remote['success']}"
        for k in local:
            d = abs(float(local[k]) - float(remote[k]))
            if d > self.diff["info"]:
                self.diff["info"], self.info_key = d, k
        self.counts["successes"] += int(local["success"])


def run(address: str, env_id: str, seed: int, steps: int, worst: Worst, reset_options=None,
        **kwargs) -> None:
    """One env of each kind, the same seed, reset options and actions; `steps` steps with a
    reset after every end."""
    local = gym.make(env_id, **kwargs)
    remote = gym.make(f"hrl/{env_id}", address=address, **kwargs)
    rng = np.random.default_rng(seed)
    obs_l, info_l = local.reset(seed=seed, options=reset_options)
    obs_r, info_r = remote.reset(seed=seed, options=reset_options)
    where = f"{env_id} {kwargs} seed {seed}"
    worst.obs(obs_l, obs_r, f"{where} reset")
    worst.info(info_l, info_r, f"{where} reset")
    for t in range(steps):
        action = rng.uniform(-1.0, 1.0, size=8).astype(np.float32)
        goal_before = obs_l["desired_goal"]
        obs_l, rew_l, term_l, trunc_l, info_l = local.step(action)
        obs_r, rew_r, term_r, trunc_r, info_r = remote.step(action)
        worst.obs(obs_l, obs_r, f"{where} step {t}")
        worst.info(info_l, info_r, f"{where} step {t}")
        worst.diff["reward"] = max(worst.diff["reward"], abs(float(rew_l) - float(rew_r)))
        assert (term_l, trunc_l) == (term_r, trunc_r), (
            f"{where} step {t}: terminated/truncated {(term_r, trunc_r)}, "
            f"Gymnasium-Robotics {(term_l, trunc_l)}")
        worst.counts["steps"] += 1
        worst.counts["truncations"] += int(trunc_l)
        worst.counts["terminations"] += int(term_l)
        # The goal a step reached moves at the next step (reset_target).
        worst.counts["goal_moves"] += int(
            not np.array_equal(local.unwrapped.goal, goal_before) and not (term_l or trunc_l))
        if term_l or trunc_l:
            obs_l, info_l = local.reset(options=reset_options)
            obs_r, info_r = remote.reset(options=reset_options)
            worst.obs(obs_l, obs_r, f"{where} reset after step {t}")
            worst.info(info_l, info_r, f"{where} reset after step {t}")
    local.close()
    remote.close()


def her_rewards(address: str) -> float:
    """compute_reward on batches of goals, as HER relabels them, in both reward types."""
    rng = np.random.default_rng(7)
    achieved = rng.uniform(-1.0, 1.0, size=(256, 2))
    desired = achieved + rng.normal(0.0, 0.4, size=(256, 2))
    worst = 0.0
    for env_id in ("AntMaze_UMaze-v5", "AntMaze_UMazeDense-v5"):
        local = gym.make(env_id).unwrapped
        remote = gym.make(f"hrl/{env_id}", address=address).unwrapped
        r_l = local.compute_reward(achieved, desired, [{}] * 256)
        r_r = remote.compute_reward(achieved, desired, [{}] * 256)
        assert r_l.shape == r_r.shape == (256,), (r_l.shape, r_r.shape)
        assert r_l.dtype == r_r.dtype, (r_l.dtype, r_r.dtype)
        worst = max(worst, float(np.max(np.abs(r_l - r_r))))
        local.close()
        remote.close()
    return worst


def main(address: str) -> int:
    for name, constant in GR_MAP_NAMES.items():
        assert MAPS[name] == getattr(gr_maps, constant), f"map {name} differs from {constant}"
    worst = Worst()
    # The U-maze through its 700-step limit; the other mazes and variants.
    run(address, "AntMaze_UMaze-v5", 0, 760, worst)
    run(address, "AntMaze_Medium_Diverse_GRDense-v5", 1, 250, worst)
    run(address, "AntMaze_Large_Diverse_G-v5", 2, 250, worst)
    run(address, "AntMaze_Open-v5", 3, 150, worst, include_cfrc_ext_in_observation=False,
        ctrl_cost_weight=0.1)
    # A map of one's own.
    own = [[1, 1, 1, 1, 1, 1], [1, "r", 0, 0, 0, 1], [1, 1, 1, 1, "g", 1], [1, 1, 1, 1, 1, 1]]
    run(address, "AntMaze_UMaze-v5", 4, 150, worst, maze_map=own)
    # Reset options that start the ant in its goal cell: goals are reached at once, so tasks
    # that end, targets that move and success are all taken.
    same_cell = {"goal_cell": (2, 3), "reset_cell": (2, 3)}
    for seed in range(12):
        run(address, "AntMaze_Open_Diverse_GR-v5", 10 + seed, 15, worst, reset_options=same_cell,
            continuing_task=False)
        run(address, "AntMaze_Open_Diverse_GR-v5", 30 + seed, 15, worst, reset_options=same_cell,
            reset_target=True)
    # Errors that say what to fix.
    errors = {}
    env = gym.make("hrl/AntMaze_UMaze-v5", address=address)
    for key, options in (("wall_cell", {"goal_cell": (0, 0)}),
                         ("outside", {"reset_cell": (9, 1)}),
                         ("unknown_option", {"goal": (1, 1)})):
        try:
            env.reset(seed=0, options=options)
            errors[key] = None
        except ValueError as e:
            errors[key] = str(e)
    # render() draws the goal into the ant's frame.
    shown = gym.make("hrl/AntMaze_UMaze-v5", address=address, render_mode="rgb_array",
                     camera="top", width=160, height=160)
    shown.reset(seed=0)
    frame, plain = shown.render(), shown.unwrapped.ant_env.render()
    goal_pixels = int(np.sum(np.any(frame != plain, axis=-1)))
    shown.close()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=True)
    env.close()
    summary = {
        **{f"worst_{k}": v for k, v in worst.diff.items()},
        "worst_info_key": worst.info_key,
        **worst.counts,
        "worst_her_reward": her_rewards(address),
        "frame_shape": list(frame.shape),
        "goal_pixels": goal_pixels,
        "check_env_warnings": [str(w.message) for w in caught],
        "errors": errors,
    }
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1] if len(sys.argv) > 1 else "127.0.0.1:50051"))
