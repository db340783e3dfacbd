//! Arenas the ant walks in: free space, an explicit list of wall boxes, or a maze map in the
//! Gymnasium-Robotics format.
//!
//! All user input is validated here, before any MJCF is generated: MuJoCo aborts the process on
//! some malformed models, so it must only ever see models we know are well formed.

use serde::{Deserialize, Serialize};

use crate::SimError;

/// Largest number of rows or columns a maze map may have.
pub const MAX_MAZE_SIDE: usize = 64;
/// Largest number of cells (rows × columns) a maze map may have.
pub const MAX_MAZE_CELLS: usize = MAX_MAZE_SIDE * MAX_MAZE_SIDE;
/// Smallest allowed maze cell size (`scale`), in metres. Below this the ant (about 0.8 across when
/// standing) cannot fit in a corridor and MuJoCo contacts become meaningless.
pub const MIN_MAZE_SCALE: f64 = 0.5;
/// Largest allowed maze cell size (`scale`), in metres.
pub const MAX_MAZE_SCALE: f64 = 20.0;
/// Largest allowed wall height, in metres.
pub const MAX_WALL_HEIGHT: f64 = 20.0;
/// Largest number of wall boxes an arena may have (a full 64×64 maze of walls).
pub const MAX_WALLS: usize = MAX_MAZE_CELLS;
/// Largest |coordinate| of a wall centre or start position, in metres. Keeps the arena well within
/// MuJoCo's numeric comfort zone (MuJoCo itself resets states beyond 1e10).
pub const MAX_COORD: f64 = 1.0e4;

/// An axis-aligned wall box standing on the floor (a geom of the world body).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WallBox {
    /// Centre of the box in the x-y plane, in metres.
    pub center: [f64; 2],
    /// Half extents of the box along x and y, in metres (both > 0).
    pub half_size: [f64; 2],
    /// Full height of the box, in metres; the box spans z ∈ [0, height].
    pub height: f64,
}

impl WallBox {
    /// Checks that every number is finite and in range; `field` names this box in errors
    /// (e.g. `walls[3]`).
    pub fn validate(&self, field: &str) -> Result<(), SimError> {
        for (i, c) in self.center.iter().enumerate() {
            if !c.is_finite() || c.abs() > MAX_COORD {
                return Err(SimError::invalid(
                    format!("{field}.center[{i}]"),
                    format!("must be a finite number within ±{MAX_COORD}, got {c}"),
                ));
            }
        }
        for (i, h) in self.half_size.iter().enumerate() {
            if !h.is_finite() || *h <= 0.0 || *h > MAX_COORD {
                return Err(SimError::invalid(
                    format!("{field}.half_size[{i}]"),
                    format!("must be a finite number in (0, {MAX_COORD}], got {h}"),
                ));
            }
        }
        if !self.height.is_finite() || self.height <= 0.0 || self.height > MAX_WALL_HEIGHT {
            return Err(SimError::invalid(
                format!("{field}.height"),
                format!(
                    "must be a finite number in (0, {MAX_WALL_HEIGHT}], got {}",
                    self.height
                ),
            ));
        }
        Ok(())
    }

    /// True when the point (x, y) lies inside the box's footprint, grown by `margin` on every side.
    pub fn contains(&self, p: [f64; 2], margin: f64) -> bool {
        (p[0] - self.center[0]).abs() <= self.half_size[0] + margin
            && (p[1] - self.center[1]).abs() <= self.half_size[1] + margin
    }
}

/// One cell of a maze map (Gymnasium-Robotics symbols).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Cell {
    /// `1`: a wall block of `scale × scale × wall_height`.
    Wall,
    /// `0`: free floor.
    Free,
    /// `r`: free floor where the ant is reset (exactly one per map).
    Reset,
    /// `g`: free floor that is a goal cell.
    Goal,
    /// `c`: free floor that may serve as reset or goal ("combined" in Gymnasium-Robotics).
    Either,
}

impl Cell {
    /// The map symbol of this cell.
    pub fn symbol(self) -> char {
        match self {
            Cell::Wall => '1',
            Cell::Free => '0',
            Cell::Reset => 'r',
            Cell::Goal => 'g',
            Cell::Either => 'c',
        }
    }

    /// Parses a map symbol (case-insensitive for letters).
    pub fn from_symbol(c: char) -> Option<Cell> {
        match c.to_ascii_lowercase() {
            '1' => Some(Cell::Wall),
            '0' => Some(Cell::Free),
            'r' => Some(Cell::Reset),
            'g' => Some(Cell::Goal),
            'c' => Some(Cell::Either),
            _ => None,
        }
    }

    /// True for every cell the ant may stand on (everything except walls).
    pub fn is_free(self) -> bool {
        self != Cell::Wall
    }
}

/// A validated maze map in the Gymnasium-Robotics format.
///
/// Row 0 is the top of the map (largest y); column 0 is the left (smallest x). The map is centred
/// on the origin exactly as in `gymnasium_robotics.envs.maze.maze.Maze`:
/// cell (row, col) has centre x = (col + 0.5)·scale − width·scale/2 and
/// y = height·scale/2 − (row + 0.5)·scale, where width = columns and height = rows.
///
/// Serialises as `{ "rows": [...], "scale": f, "wall_height": f }`; deserialising validates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "MazeMapSpec", into = "MazeMapSpec")]
pub struct MazeMap {
    cells: Vec<Vec<Cell>>,
    scale: f64,
    wall_height: f64,
}

/// The unvalidated wire form of a [`MazeMap`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MazeMapSpec {
    /// One string per row, top row first, one symbol per cell (`1`, `0`, `r`, `g`, `c`);
    /// spaces and commas between symbols are ignored.
    pub rows: Vec<String>,
    /// Cell size in metres (Gymnasium-Robotics' `maze_size_scaling`).
    pub scale: f64,
    /// Wall height in metres (absolute, not multiplied by `scale`).
    pub wall_height: f64,
}

impl TryFrom<MazeMapSpec> for MazeMap {
    type Error = SimError;
    fn try_from(s: MazeMapSpec) -> Result<Self, SimError> {
        MazeMap::parse(&s.rows, s.scale, s.wall_height)
    }
}

impl From<MazeMap> for MazeMapSpec {
    fn from(m: MazeMap) -> Self {
        MazeMapSpec {
            rows: m.rows(),
            scale: m.scale,
            wall_height: m.wall_height,
        }
    }
}

impl MazeMap {
    /// Parses and validates a map.
    ///
    /// `rows` holds one string per row, top row first; each character is a cell
    /// (`1` wall, `0` free, `r` reset, `g` goal, `c` either); spaces and commas are ignored so
    /// `"1, 0, r"` also works. `scale` is the cell size and `wall_height` the absolute wall height,
    /// both in metres.
    ///
    /// Errors (each names the field): no rows; an empty or ragged row; an unknown symbol; more than
    /// [`MAX_MAZE_SIDE`] rows or columns; no `r` or more than one `r`; `scale` outside
    /// [[`MIN_MAZE_SCALE`], [`MAX_MAZE_SCALE`]] or not finite; `wall_height` outside
    /// (0, [`MAX_WALL_HEIGHT`]] or not finite.
    pub fn parse(rows: &[String], scale: f64, wall_height: f64) -> Result<MazeMap, SimError> {
        if !scale.is_finite() || !(MIN_MAZE_SCALE..=MAX_MAZE_SCALE).contains(&scale) {
            return Err(SimError::invalid(
                "maze.scale",
                format!(
                    "must be a finite cell size in [{MIN_MAZE_SCALE}, {MAX_MAZE_SCALE}] metres, got {scale}"
                ),
            ));
        }
        if !wall_height.is_finite() || wall_height <= 0.0 || wall_height > MAX_WALL_HEIGHT {
            return Err(SimError::invalid(
                "maze.wall_height",
                format!(
                    "must be a finite height in (0, {MAX_WALL_HEIGHT}] metres, got {wall_height}"
                ),
            ));
        }
        if rows.is_empty() {
            return Err(SimError::invalid(
                "maze.rows",
                "the map has no rows; send one string per row, e.g. [\"111\", \"1r1\", \"111\"]",
            ));
        }
        if rows.len() > MAX_MAZE_SIDE {
            return Err(SimError::invalid(
                "maze.rows",
                format!(
                    "the map has {} rows, at most {MAX_MAZE_SIDE} are allowed",
                    rows.len()
                ),
            ));
        }
        let mut cells: Vec<Vec<Cell>> = Vec::with_capacity(rows.len());
        let mut width: Option<usize> = None;
        let mut reset: Vec<(usize, usize)> = Vec::new();
        for (r, text) in rows.iter().enumerate() {
            // Checked before parsing so that a huge string costs nothing.
            if text.len() > 4 * MAX_MAZE_SIDE + 64 {
                return Err(SimError::invalid(
                    format!("maze.rows[{r}]"),
                    format!("row is too long; at most {MAX_MAZE_SIDE} cells are allowed"),
                ));
            }
            let mut row = Vec::new();
            for ch in text.chars().filter(|c| !c.is_whitespace() && *c != ',') {
                let col = row.len();
                let cell = Cell::from_symbol(ch).ok_or_else(|| {
                    SimError::invalid(
                        format!("maze.rows[{r}][{col}]"),
                        format!(
                            "unknown symbol {ch:?}; use 1 (wall), 0 (free), r (reset), g (goal) or c (reset or goal)"
                        ),
                    )
                })?;
                if cell == Cell::Reset {
                    reset.push((r, col));
                }
                row.push(cell);
            }
            if row.is_empty() {
                return Err(SimError::invalid(
                    format!("maze.rows[{r}]"),
                    "row is empty; every row needs at least one cell",
                ));
            }
            if row.len() > MAX_MAZE_SIDE {
                return Err(SimError::invalid(
                    format!("maze.rows[{r}]"),
                    format!(
                        "row has {} cells, at most {MAX_MAZE_SIDE} are allowed",
                        row.len()
                    ),
                ));
            }
            match width {
                None => width = Some(row.len()),
                Some(w) if w != row.len() => {
                    return Err(SimError::invalid(
                        format!("maze.rows[{r}]"),
                        format!(
                            "row has {} cells, expected {w} (the length of row 0); all rows must be equally long",
                            row.len()
                        ),
                    ));
                }
                Some(_) => {}
            }
            cells.push(row);
        }
        let total = cells.len() * width.unwrap_or(0);
        if total > MAX_MAZE_CELLS {
            return Err(SimError::invalid(
                "maze.rows",
                format!("the map has {total} cells, at most {MAX_MAZE_CELLS} are allowed"),
            ));
        }
        match reset.as_slice() {
            [_] => {}
            [] => {
                return Err(SimError::invalid(
                    "maze.rows",
                    "the map has no reset cell; mark exactly one free cell with r",
                ));
            }
            [first, second, ..] => {
                return Err(SimError::invalid(
                    format!("maze.rows[{}][{}]", second.0, second.1),
                    format!(
                        "second reset cell r (the first is at row {}, column {}); a map needs exactly one r",
                        first.0, first.1
                    ),
                ));
            }
        }
        Ok(MazeMap {
            cells,
            scale,
            wall_height,
        })
    }

    /// The map as strings, one per row, top row first (the canonical form `parse` accepts).
    pub fn rows(&self) -> Vec<String> {
        self.cells
            .iter()
            .map(|row| row.iter().map(|c| c.symbol()).collect())
            .collect()
    }

    /// Cell size in metres.
    pub fn scale(&self) -> f64 {
        self.scale
    }

    /// Wall height in metres.
    pub fn wall_height(&self) -> f64 {
        self.wall_height
    }

    /// Number of rows.
    pub fn n_rows(&self) -> usize {
        self.cells.len()
    }

    /// Number of columns.
    pub fn n_cols(&self) -> usize {
        self.cells.first().map_or(0, Vec::len)
    }

    /// The cell at (row, col), or `None` outside the map.
    pub fn cell(&self, row: usize, col: usize) -> Option<Cell> {
        self.cells.get(row).and_then(|r| r.get(col)).copied()
    }

    /// World x-y of the centre of cell (row, col) (Gymnasium-Robotics convention, see the type
    /// docs). Defined for any indices, also outside the map.
    pub fn cell_center(&self, row: usize, col: usize) -> [f64; 2] {
        let width = self.n_cols() as f64 * self.scale;
        let height = self.n_rows() as f64 * self.scale;
        [
            (col as f64 + 0.5) * self.scale - width / 2.0,
            height / 2.0 - (row as f64 + 0.5) * self.scale,
        ]
    }

    /// The (row, col) of the cell containing world point (x, y), or `None` outside the map.
    pub fn cell_at(&self, p: [f64; 2]) -> Option<(usize, usize)> {
        let width = self.n_cols() as f64 * self.scale;
        let height = self.n_rows() as f64 * self.scale;
        let col = ((p[0] + width / 2.0) / self.scale).floor();
        let row = ((height / 2.0 - p[1]) / self.scale).floor();
        if !(col.is_finite() && row.is_finite()) || col < 0.0 || row < 0.0 {
            return None;
        }
        let (row, col) = (row as usize, col as usize);
        (row < self.n_rows() && col < self.n_cols()).then_some((row, col))
    }

    /// The (row, col) of the single `r` cell.
    pub fn reset_cell(&self) -> (usize, usize) {
        self.cells_where(|c| c == Cell::Reset)
            .first()
            .copied()
            // `parse` guarantees exactly one reset cell; the fallback is never taken.
            .unwrap_or((0, 0))
    }

    /// World x-y of the centre of the `r` cell: where the ant starts.
    pub fn reset_position(&self) -> [f64; 2] {
        let (r, c) = self.reset_cell();
        self.cell_center(r, c)
    }

    /// (row, col) of every goal candidate (`g` and `c` cells), row-major order.
    pub fn goal_cells(&self) -> Vec<(usize, usize)> {
        self.cells_where(|c| matches!(c, Cell::Goal | Cell::Either))
    }

    /// World x-y of the centre of every goal candidate (`g` and `c` cells), row-major order.
    pub fn goal_positions(&self) -> Vec<[f64; 2]> {
        self.goal_cells()
            .into_iter()
            .map(|(r, c)| self.cell_center(r, c))
            .collect()
    }

    /// (row, col) of every cell the ant may stand on (everything but walls), row-major order.
    pub fn free_cells(&self) -> Vec<(usize, usize)> {
        self.cells_where(Cell::is_free)
    }

    /// World x-y of the centre of every free cell, row-major order.
    pub fn free_positions(&self) -> Vec<[f64; 2]> {
        self.free_cells()
            .into_iter()
            .map(|(r, c)| self.cell_center(r, c))
            .collect()
    }

    /// One wall box per `1` cell, row-major order, exactly like Gymnasium-Robotics
    /// (a `scale × scale` footprint, `wall_height` tall).
    pub fn walls(&self) -> Vec<WallBox> {
        self.cells_where(|c| c == Cell::Wall)
            .into_iter()
            .map(|(r, c)| WallBox {
                center: self.cell_center(r, c),
                half_size: [self.scale / 2.0, self.scale / 2.0],
                height: self.wall_height,
            })
            .collect()
    }

    fn cells_where(&self, pred: impl Fn(Cell) -> bool) -> Vec<(usize, usize)> {
        let mut out = Vec::new();
        for (r, row) in self.cells.iter().enumerate() {
            for (c, cell) in row.iter().enumerate() {
                if pred(*cell) {
                    out.push((r, c));
                }
            }
        }
        out
    }
}

/// Where the ant walks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Arena {
    /// An unbounded floor; the ant starts at the origin.
    Free,
    /// A floor with explicit wall boxes.
    Walls {
        /// The wall boxes.
        walls: Vec<WallBox>,
        /// Where the ant starts (torso x-y).
        start: [f64; 2],
    },
    /// A maze map; the ant starts in the centre of the `r` cell.
    Maze(MazeMap),
}

/// Names and one-line descriptions of the built-in arenas, for [`Arena::builtin`].
pub const BUILTIN_ARENAS: &[(&str, &str)] = &[
    ("free", "unbounded flat floor, start (0, 0)"),
    (
        "cross",
        "SAC-LSP cross maze: 12 wall boxes 1 high, start (0, 0), goals (6, -6), (6, 6), (12, 0)",
    ),
    (
        "skull",
        "7x7 maze map, scale 3, walls 1.5 high, 4 goal cells in the corners",
    ),
    (
        "complex",
        "11x10 maze map with loops and dead ends, scale 3, walls 1.5 high, any free cell a goal",
    ),
    (
        "antmaze-umaze",
        "D4RL / Gymnasium-Robotics U maze (5x5), scale 4, walls 2 high",
    ),
    (
        "antmaze-medium",
        "D4RL / Gymnasium-Robotics medium maze (8x8), scale 4, walls 2 high",
    ),
    (
        "antmaze-large",
        "D4RL / Gymnasium-Robotics large maze (9x12), scale 4, walls 2 high",
    ),
];

/// The cross maze of SAC-LSP (DESIGN.md §5): (centre x, centre y, half x, half y), walls 1 high.
const CROSS_WALLS: [[f64; 4]; 12] = [
    [1.0, -2.5, 3.0, 0.5],
    [-2.0, 0.0, 0.5, 3.0],
    [1.0, 2.5, 3.0, 0.5],
    [3.5, 5.0, 0.5, 3.0],
    [6.0, 7.5, 3.0, 0.5],
    [8.5, 5.0, 0.5, 3.0],
    [11.0, -2.5, 3.0, 0.5],
    [13.5, 0.0, 0.5, 3.0],
    [11.0, 2.5, 3.0, 0.5],
    [3.5, -5.0, 0.5, 3.0],
    [6.0, -7.5, 3.0, 0.5],
    [8.5, -5.0, 0.5, 3.0],
];

/// Goals of the cross maze (DESIGN.md §5); the fixed-goal task uses the last one.
pub const CROSS_GOALS: [[f64; 2]; 3] = [[6.0, -6.0], [6.0, 6.0], [12.0, 0.0]];

/// Skull map (DESIGN.md §5).
const SKULL: &[&str] = &[
    "1111111", "1g010g1", "1010101", "100r001", "1101011", "1g000g1", "1111111",
];

/// Complex map (DESIGN.md §5).
const COMPLEX: &[&str] = &[
    "1111111111",
    "1r00010001",
    "1011010101",
    "1000000101",
    "1110111101",
    "1000100001",
    "1011101111",
    "1000001001",
    "1011100001",
    "1000101101",
    "1111111111",
];

/// D4RL `U_MAZE_TEST` (antmaze-umaze-v2), from `d4rl/locomotion/maze_env.py`.
const ANTMAZE_UMAZE: &[&str] = &["11111", "1r001", "11101", "1g001", "11111"];

/// D4RL `BIG_MAZE_TEST` (antmaze-medium-*-v2).
const ANTMAZE_MEDIUM: &[&str] = &[
    "11111111", "1r011001", "10010001", "11000111", "10010001", "10100101", "100010g1", "11111111",
];

/// D4RL `HARDEST_MAZE_TEST` (antmaze-large-*-v2).
const ANTMAZE_LARGE: &[&str] = &[
    "111111111111",
    "1r0001000001",
    "101101010101",
    "100000010001",
    "101111011101",
    "100101000001",
    "110101010111",
    "100100010g01",
    "111111111111",
];

fn builtin_map(rows: &[&str], scale: f64, wall_height: f64) -> Result<Arena, SimError> {
    let rows: Vec<String> = rows.iter().map(|s| (*s).to_owned()).collect();
    Ok(Arena::Maze(MazeMap::parse(&rows, scale, wall_height)?))
}

impl Arena {
    /// A built-in arena by name (see [`BUILTIN_ARENAS`]).
    pub fn builtin(name: &str) -> Result<Arena, SimError> {
        match name {
            "free" => Ok(Arena::Free),
            "cross" => Ok(Arena::Walls {
                walls: CROSS_WALLS
                    .iter()
                    .map(|w| WallBox {
                        center: [w[0], w[1]],
                        half_size: [w[2], w[3]],
                        height: 1.0,
                    })
                    .collect(),
                start: [0.0, 0.0],
            }),
            // Walls 0.5·scale high, the Gymnasium-Robotics ratio (maze_height 0.5).
            "skull" => builtin_map(SKULL, 3.0, 1.5),
            "complex" => builtin_map(COMPLEX, 3.0, 1.5),
            "antmaze-umaze" => builtin_map(ANTMAZE_UMAZE, 4.0, 2.0),
            "antmaze-medium" => builtin_map(ANTMAZE_MEDIUM, 4.0, 2.0),
            "antmaze-large" => builtin_map(ANTMAZE_LARGE, 4.0, 2.0),
            other => Err(SimError::UnknownArena {
                name: other.to_owned(),
                known: BUILTIN_ARENAS
                    .iter()
                    .map(|(n, _)| *n)
                    .collect::<Vec<_>>()
                    .join(", "),
            }),
        }
    }

    /// Torso x-y where the ant starts (before reset noise).
    pub fn start(&self) -> [f64; 2] {
        match self {
            Arena::Free => [0.0, 0.0],
            Arena::Walls { start, .. } => *start,
            Arena::Maze(m) => m.reset_position(),
        }
    }

    /// Every wall box of the arena (empty for free space).
    pub fn walls(&self) -> Vec<WallBox> {
        match self {
            Arena::Free => Vec::new(),
            Arena::Walls { walls, .. } => walls.clone(),
            Arena::Maze(m) => m.walls(),
        }
    }

    /// Checks user-supplied numbers (maze maps are already valid by construction).
    pub fn validate(&self) -> Result<(), SimError> {
        match self {
            Arena::Free | Arena::Maze(_) => Ok(()),
            Arena::Walls { walls, start } => {
                if walls.len() > MAX_WALLS {
                    return Err(SimError::invalid(
                        "arena.walls",
                        format!(
                            "{} wall boxes, at most {MAX_WALLS} are allowed",
                            walls.len()
                        ),
                    ));
                }
                for (i, w) in walls.iter().enumerate() {
                    w.validate(&format!("arena.walls[{i}]"))?;
                }
                for (i, s) in start.iter().enumerate() {
                    if !s.is_finite() || s.abs() > MAX_COORD {
                        return Err(SimError::invalid(
                            format!("arena.start[{i}]"),
                            format!("must be a finite number within ±{MAX_COORD}, got {s}"),
                        ));
                    }
                }
                // A torso started inside a wall would be shot out by the contact solver.
                if let Some(i) = walls.iter().position(|w| w.contains(*start, 0.0)) {
                    return Err(SimError::invalid(
                        "arena.start",
                        format!(
                            "({}, {}) lies inside arena.walls[{i}]; start the ant on free floor",
                            start[0], start[1]
                        ),
                    ));
                }
                Ok(())
            }
        }
    }
}
