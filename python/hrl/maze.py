"""``RemoteAntMaze``: Gymnasium-Robotics' AntMaze (v5) on hrl-server, goal-conditioned.

The maze is built as Gymnasium-Robotics builds it: one ``scale`` x ``scale`` box per wall
cell (scale 4 m, walls 0.5 x 4 = 2 m high) added to Ant-v5's model as world geoms, so the
server simulates the same physics as ``gymnasium_robotics``' ``AntMazeEnv``. The goal logic
(goal and reset cells, their noise, the sparse or dense reward, success, termination,
``reset_target``) runs here with this env's ``np_random``, in Gymnasium-Robotics' order, so the
same seed and actions give the same episode as ``gymnasium.make("AntMaze_UMaze-v5")``.

Importing ``hrl`` registers ``hrl/AntMaze_<Map>[Dense]-v5`` for every Gymnasium-Robotics
AntMaze map (``UMaze``, ``Open``, ``Medium``, ``Large`` and their ``_Diverse_G`` /
``_Diverse_GR`` variants) with its episode limit; ``maze_map=`` takes any map of your own in
the same format (rows of ``1`` wall, ``0`` free, ``"r"`` reset, ``"g"`` goal, ``"c"`` both).
"""

from __future__ import annotations

import math

import gymnasium
import numpy as np
from gymnasium import spaces

from hrl.gym import RemoteAnt, render_frame
from hrl.v1 import environment_pb2 as pb

RESET, GOAL, COMBINED = "r", "g", "c"
# Gymnasium-Robotics' AntMaze constants: cell side, wall height (in cells), position noise
# (in cells) and the success radius.
MAZE_SIZE_SCALING = 4.0
MAZE_HEIGHT = 0.5
POSITION_NOISE_RANGE = 0.25
SUCCESS_DISTANCE = 0.45


def _rows(*rows: str) -> list[list[int | str]]:
    return [[int(c) if c in "01" else c for c in row] for row in rows]


# Gymnasium-Robotics' maps (gymnasium_robotics.envs.maze.maps, from D4RL), one string per row.
MAPS: dict[str, list[list[int | str]]] = {
    "UMaze": _rows("11111", "10001", "11101", "10001", "11111"),
    "Open": _rows("1111111", "1000001", "1000001", "1000001", "1111111"),
    "Open_Diverse_G": _rows("1111111", "1rgggg1", "1ggggg1", "1ggggg1", "1111111"),
    "Open_Diverse_GR": _rows("1111111", "1ccccc1", "1ccccc1", "1ccccc1", "1111111"),
    "Medium": _rows("11111111", "10011001", "10010001", "11000111", "10010001", "10100101",
                    "10001001", "11111111"),
    "Medium_Diverse_G": _rows("11111111", "1r011001", "100100g1", "11000111", "10010001",
                              "1g100101", "10001g01", "11111111"),
    "Medium_Diverse_GR": _rows("11111111", "1c011001", "100100c1", "11000111", "10010001",
                               "1c100101", "10001c01", "11111111"),
    "Large": _rows("111111111111", "100001000001", "101101010101", "100000010001",
                   "101111011101", "100101000001", "110101010111", "100100010001",
                   "111111111111"),
    "Large_Diverse_G": _rows("111111111111", "1r0001g00001", "101101010101", "10000g0100g1",
                             "101111011101", "10g101000001", "110101010111", "1001g0g10g01",
                             "111111111111"),
    "Large_Diverse_GR": _rows("111111111111", "1c0001c00001", "101101010101", "10000c0100c1",
                              "101111011101", "10c101000001", "110101010111", "1001c0c10c01",
                              "111111111111"),
}
# Gymnasium-Robotics' max_episode_steps per map.
EPISODE_STEPS = {name: 700 if name.startswith(("UMaze", "Open")) else 1000 for name in MAPS}


class Maze:
    """A maze map's geometry, with Gymnasium-Robotics' ``Maze`` attributes: the map centred on
    the origin, row 0 at the top (largest y), and the goal and reset locations (cell centres;
    when a map marks none, every free cell serves)."""

    def __init__(self, maze_map, maze_size_scaling: float = MAZE_SIZE_SCALING,
                 maze_height: float = MAZE_HEIGHT):
        if not maze_map or not all(len(row) == len(maze_map[0]) for row in maze_map):
            raise ValueError("maze_map: a non-empty list of rows, all of the same length")
        self.maze_map = maze_map
        self.maze_size_scaling = maze_size_scaling
        self.maze_height = maze_height
        self.map_length = len(maze_map)
        self.map_width = len(maze_map[0])
        self.x_map_center = self.map_width / 2 * maze_size_scaling
        self.y_map_center = self.map_length / 2 * maze_size_scaling
        self.walls: list[np.ndarray] = []
        goals, resets, combined, empty = [], [], [], []
        for i, row in enumerate(maze_map):
            for j, cell in enumerate(row):
                xy = self.cell_rowcol_to_xy(np.array([i, j]))
                where = {1: self.walls, 0: empty, RESET: resets, GOAL: goals,
                         COMBINED: combined}.get(cell)
                if where is None:
                    raise ValueError(f"maze_map[{i}][{j}] is {cell!r}: use 1, 0, 'r', 'g' or 'c'")
                where.append(xy)
        if not empty and not (goals or resets or combined):
            raise ValueError("maze_map has no free cell")
        # Gymnasium-Robotics' rule: locations a map leaves out are the free cells.
        if not goals and not resets and not combined:
            combined = empty
        elif not resets and not combined:
            resets = empty
        elif not goals and not combined:
            goals = empty
        self.combined_locations = combined
        self.unique_goal_locations = goals + combined
        self.unique_reset_locations = resets + combined

    def cell_rowcol_to_xy(self, rowcol_pos) -> np.ndarray:
        """The world x-y of the centre of cell (row, column)."""
        x = (rowcol_pos[1] + 0.5) * self.maze_size_scaling - self.x_map_center
        y = self.y_map_center - (rowcol_pos[0] + 0.5) * self.maze_size_scaling
        return np.array([x, y])

    def cell_xy_to_rowcol(self, xy_pos) -> np.ndarray:
        """The (row, column) of the cell that holds world point x-y."""
        i = math.floor((self.y_map_center - xy_pos[1]) / self.maze_size_scaling)
        j = math.floor((xy_pos[0] + self.x_map_center) / self.maze_size_scaling)
        return np.array([i, j])

    def arena(self) -> pb.ArenaSpec:
        """The maze's walls as the server's arena: a box per wall cell, on the floor."""
        half = 0.5 * self.maze_size_scaling
        walls = [pb.WallBox(center_x=x, center_y=y, half_x=half, half_y=half,
                            height=self.maze_height * self.maze_size_scaling)
                 for x, y in self.walls]
        start = self.unique_reset_locations[0]
        return pb.ArenaSpec(walls=pb.WallList(walls=walls, start_x=start[0], start_y=start[1]))

    def check_cell(self, cell, what: str) -> np.ndarray:
        """The centre of a free cell given as ``options[what]``, or a ValueError."""
        row, col = (int(c) for c in cell)
        if not (0 <= row < self.map_length and 0 <= col < self.map_width):
            raise ValueError(f"options[{what!r}] {tuple(cell)} lies outside the "
                             f"{self.map_length} x {self.map_width} map")
        if self.maze_map[row][col] == 1:
            raise ValueError(f"options[{what!r}] {tuple(cell)} is a wall cell")
        return self.cell_rowcol_to_xy(np.array([row, col]))


class RemoteAntMaze(gymnasium.Env):
    """Gymnasium-Robotics' ``AntMazeEnv`` (v5) with the ant simulated by hrl-server.

    ``maze_map``, ``reward_type`` (``"sparse"``: 1 within 0.45 m of the goal, else 0;
    ``"dense"``: exp(-distance)), ``continuing_task`` and ``reset_target`` have
    Gymnasium-Robotics' meaning, and so do ``reset(options={"goal_cell": (row, col),
    "reset_cell": (row, col)})``, ``compute_reward`` / ``compute_terminated`` /
    ``compute_truncated`` (vectorised, as HER calls them) and ``info["success"]``. The
    observation is a ``Dict`` of ``observation`` (Ant-v5's, without x-y), ``achieved_goal``
    (x-y) and ``desired_goal``. Every other keyword argument is :class:`hrl.gym.RemoteAnt`'s:
    the connection (``address``, ``token``, TLS, ``timeout``), rendering and Ant-v5's options."""

    metadata = RemoteAnt.metadata

    def __init__(self, maze_map=MAPS["UMaze"], reward_type: str = "sparse",
                 continuing_task: bool = True, reset_target: bool = False, **kwargs):
        if reward_type not in ("sparse", "dense"):
            raise ValueError(f"reward_type: 'sparse' or 'dense', got {reward_type!r}")
        self.reward_type = reward_type
        self.continuing_task = continuing_task
        self.reset_target = reset_target
        self.position_noise_range = POSITION_NOISE_RANGE
        self.maze = Maze(maze_map)
        # As Gymnasium-Robotics' AntEnv: x-y in front of the observation (they are the achieved
        # goal), no reset noise of its own (the maze's noise moves init_qpos instead).
        self.ant_env = RemoteAnt(arena=self.maze.arena(), reset_noise_scale=0.0,
                                 exclude_current_positions_from_observation=False, **kwargs)
        self.render_mode = self.ant_env.render_mode
        self.action_space = self.ant_env.action_space
        n = self.ant_env.observation_space.shape[0] - 2
        self.observation_space = spaces.Dict(dict(
            observation=spaces.Box(-np.inf, np.inf, shape=(n,), dtype="float64"),
            achieved_goal=spaces.Box(-np.inf, np.inf, shape=(2,), dtype="float64"),
            desired_goal=spaces.Box(-np.inf, np.inf, shape=(2,), dtype="float64"),
        ))
        self.goal = np.zeros(2)
        self.reset_pos = np.zeros(2)

    def generate_target_goal(self) -> np.ndarray:
        """A goal location drawn uniformly from the map's (no noise yet)."""
        goals = self.maze.unique_goal_locations
        return goals[self.np_random.integers(low=0, high=len(goals))].copy()

    def generate_reset_pos(self) -> np.ndarray:
        """A reset location more than half a cell from the goal (no noise yet)."""
        resets = self.maze.unique_reset_locations
        reset_pos = self.goal.copy()
        while np.linalg.norm(reset_pos - self.goal) <= 0.5 * self.maze.maze_size_scaling:
            reset_pos = resets[self.np_random.integers(low=0, high=len(resets))].copy()
        return reset_pos

    def add_xy_position_noise(self, xy_pos: np.ndarray) -> np.ndarray:
        """``xy_pos`` moved by up to a quarter cell along x and along y, in place."""
        r, s = self.position_noise_range, self.maze.maze_size_scaling
        xy_pos[0] += self.np_random.uniform(low=-r, high=r) * s
        xy_pos[1] += self.np_random.uniform(low=-r, high=r) * s
        return xy_pos

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        unknown = sorted(set(options) - {"goal_cell", "reset_cell"})
        if unknown:
            raise ValueError(f"reset options {unknown}: only 'goal_cell' and 'reset_cell'")
        # Gymnasium-Robotics' draw order: goal cell, goal noise, reset cell, reset noise.
        goal_cell, reset_cell = options.get("goal_cell"), options.get("reset_cell")
        goal = (self.maze.check_cell(goal_cell, "goal_cell") if goal_cell is not None
                else self.generate_target_goal())
        self.goal = self.add_xy_position_noise(goal)
        reset_pos = (self.maze.check_cell(reset_cell, "reset_cell") if reset_cell is not None
                     else self.generate_reset_pos())
        self.reset_pos = self.add_xy_position_noise(reset_pos)
        self.ant_env.init_qpos[:2] = self.reset_pos
        ant_obs, info = self.ant_env.reset(seed=seed)
        obs = self._get_obs(ant_obs)
        info["success"] = self._succeeded(obs["achieved_goal"])
        return obs, info

    def step(self, action):
        ant_obs, _, _, _, info = self.ant_env.step(action)
        obs = self._get_obs(ant_obs)
        reward = self.compute_reward(obs["achieved_goal"], self.goal, info)
        terminated = self.compute_terminated(obs["achieved_goal"], self.goal, info)
        truncated = self.compute_truncated(obs["achieved_goal"], self.goal, info)
        info["success"] = self._succeeded(obs["achieved_goal"])
        self.update_goal(obs["achieved_goal"])
        return obs, reward, terminated, truncated, info

    def compute_reward(self, achieved_goal, desired_goal, info):
        """The reward for reaching ``achieved_goal`` when ``desired_goal`` was asked; both may be
        batches (..., 2), as Hindsight Experience Replay relabels them."""
        distance = np.linalg.norm(achieved_goal - desired_goal, axis=-1)
        if self.reward_type == "dense":
            return np.exp(-distance)
        return (distance <= SUCCESS_DISTANCE).astype(np.float64)

    def compute_terminated(self, achieved_goal, desired_goal, info) -> bool:
        """Only a task that does not continue ends, when the goal is reached."""
        if self.continuing_task:
            return False
        return bool(np.linalg.norm(achieved_goal - desired_goal) <= SUCCESS_DISTANCE)

    def compute_truncated(self, achieved_goal, desired_goal, info) -> bool:
        """Never: the episode limit (``max_episode_steps``) truncates."""
        return False

    def update_goal(self, achieved_goal: np.ndarray) -> None:
        """With ``continuing_task`` and ``reset_target``, a reached goal moves to a new one."""
        if (self.continuing_task and self.reset_target and self._succeeded(achieved_goal)
                and len(self.maze.unique_goal_locations) > 1):
            while self._succeeded(achieved_goal):
                self.goal = self.add_xy_position_noise(self.generate_target_goal())

    def render(self):
        """The ant's frame with the goal drawn as a ball (Gymnasium-Robotics' target)."""
        return render_frame(self.ant_env, goal=self.goal)

    def close(self):
        self.ant_env.close()

    def _succeeded(self, achieved_goal) -> bool:
        return bool(np.linalg.norm(achieved_goal - self.goal) <= SUCCESS_DISTANCE)

    def _get_obs(self, ant_obs: np.ndarray) -> dict:
        return {
            "observation": ant_obs[2:].copy(),
            "achieved_goal": ant_obs[:2].copy(),
            "desired_goal": self.goal.copy(),
        }


def register_all() -> None:
    """Registers ``hrl/AntMaze_<Map>[Dense]-v5`` for every map in :data:`MAPS`."""
    for reward_type, suffix in (("sparse", ""), ("dense", "Dense")):
        for name, maze_map in MAPS.items():
            gymnasium.register(
                id=f"hrl/AntMaze_{name}{suffix}-v5",
                entry_point="hrl.maze:RemoteAntMaze",
                kwargs={"maze_map": maze_map, "reward_type": reward_type},
                max_episode_steps=EPISODE_STEPS[name],
            )
