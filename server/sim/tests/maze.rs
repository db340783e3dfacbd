//! Maze map parsing, validation and geometry (no physics).

// A failed unwrap is how a test reports failure.
#![allow(clippy::unwrap_used)]

use hrl_sim::{Arena, Cell, Gear, MazeMap, SimError, ant_xml};

fn rows(r: &[&str]) -> Vec<String> {
    r.iter().map(|s| (*s).to_owned()).collect()
}

fn err(r: &[&str], scale: f64, height: f64) -> (String, String) {
    match MazeMap::parse(&rows(r), scale, height).unwrap_err() {
        SimError::InvalidArgument { field, reason } => (field, reason),
        other => panic!("expected InvalidArgument, got {other:?}"),
    }
}

#[test]
fn ragged_row_is_rejected_with_its_index() {
    let (field, reason) = err(
        &["1111111", "1r00001", "1000001", "100001", "1111111"],
        3.0,
        1.0,
    );
    assert_eq!(field, "maze.rows[3]");
    assert_eq!(
        reason.split(';').next().unwrap(),
        "row has 6 cells, expected 7 (the length of row 0)"
    );
    let (field, _) = err(&["111", "1r1", ""], 3.0, 1.0);
    assert_eq!(field, "maze.rows[2]");
    let (field, _) = err(&[], 3.0, 1.0);
    assert_eq!(field, "maze.rows");
}

#[test]
fn reset_cell_must_be_unique() {
    let (field, reason) = err(&["111", "101", "111"], 3.0, 1.0);
    assert_eq!(field, "maze.rows");
    assert!(reason.contains("no reset cell"), "{reason}");
    let (field, reason) = err(&["11111", "1r0r1", "11111"], 3.0, 1.0);
    assert_eq!(field, "maze.rows[1][3]");
    assert!(reason.contains("exactly one r"), "{reason}");
}

#[test]
fn unknown_symbol_is_rejected_with_its_cell() {
    let (field, reason) = err(&["111", "1r1", "1x1", "111"], 3.0, 1.0);
    assert_eq!(field, "maze.rows[2][1]");
    assert!(reason.contains("'x'"), "{reason}");
}

#[test]
fn too_large_maps_are_rejected() {
    let wide = format!("r{}", "0".repeat(64));
    let (field, reason) = err(&[wide.as_str()], 3.0, 1.0);
    assert_eq!(field, "maze.rows[0]");
    assert!(reason.contains("at most 64"), "{reason}");
    let mut tall = vec!["r"];
    tall.extend(std::iter::repeat_n("0", 64));
    let (field, _) = err(&tall, 3.0, 1.0);
    assert_eq!(field, "maze.rows");
    // A huge string is refused before it is scanned.
    let huge = "0".repeat(1_000_000);
    let (field, _) = err(&["r", huge.as_str()], 3.0, 1.0);
    assert_eq!(field, "maze.rows[1]");
    // 64 x 64 is the largest accepted.
    let mut max: Vec<String> = vec!["0".repeat(64); 64];
    max[0].replace_range(0..1, "r");
    assert!(MazeMap::parse(&max, 1.0, 1.0).is_ok());
}

#[test]
fn scale_and_height_must_be_finite_and_in_range() {
    let ok = ["111", "1r1", "111"];
    for s in [f64::NAN, f64::INFINITY, 0.0, -3.0, 0.1, 1e9] {
        assert_eq!(err(&ok, s, 1.0).0, "maze.scale", "scale {s}");
    }
    for h in [f64::NAN, f64::NEG_INFINITY, 0.0, -1.0, 1e9] {
        assert_eq!(err(&ok, 3.0, h).0, "maze.wall_height", "height {h}");
    }
}

#[test]
fn separators_and_case_are_accepted() {
    let m = MazeMap::parse(&rows(&["1, 1, 1", "1 R 1", "1,1,1"]), 2.0, 1.0).unwrap();
    assert_eq!(m.rows(), vec!["111", "1r1", "111"]);
    assert_eq!(m.cell(1, 1), Some(Cell::Reset));
}

#[test]
fn geometry_follows_gymnasium_robotics() {
    // antmaze-umaze: 5 x 5 cells of 4 m, centred on the origin.
    let Arena::Maze(m) = Arena::builtin("antmaze-umaze").unwrap() else {
        panic!("umaze is a map")
    };
    assert_eq!(
        (m.n_rows(), m.n_cols(), m.scale(), m.wall_height()),
        (5, 5, 4.0, 2.0)
    );
    assert_eq!(m.cell_center(0, 0), [-8.0, 8.0]);
    assert_eq!(m.cell_center(4, 4), [8.0, -8.0]);
    assert_eq!(m.reset_position(), [-4.0, 4.0]);
    assert_eq!(m.goal_positions(), vec![[-4.0, -4.0]]);
    assert_eq!(m.free_cells().len(), 7);
    assert_eq!(m.free_positions().len(), 7);
    let walls = m.walls();
    assert_eq!(walls.len(), 18);
    assert!(
        walls
            .iter()
            .all(|w| w.half_size == [2.0, 2.0] && w.height == 2.0)
    );
    assert_eq!(m.cell_at([-4.0, 4.0]), Some((1, 1)));
    assert_eq!(m.cell_at([-9.99, 9.99]), Some((0, 0)));
    assert_eq!(m.cell_at([10.5, 0.0]), None);
    for (r, c) in m.free_cells() {
        assert_eq!(m.cell_at(m.cell_center(r, c)), Some((r, c)));
    }
}

#[test]
fn builtin_maps_have_the_documented_shape() {
    let map = |name| match Arena::builtin(name).unwrap() {
        Arena::Maze(m) => m,
        _ => panic!("{name} is a map"),
    };
    let skull = map("skull");
    assert_eq!((skull.n_rows(), skull.n_cols(), skull.scale()), (7, 7, 3.0));
    assert_eq!(skull.goal_cells().len(), 4);
    assert_eq!(skull.reset_position(), [0.0, 0.0]);
    let complex = map("complex");
    assert_eq!(
        (complex.n_rows(), complex.n_cols(), complex.scale()),
        (11, 10, 3.0)
    );
    assert_eq!(complex.reset_cell(), (1, 1));
    // The areas of DESIGN.md: skull about 1.7x the cross's free area, complex about 4.2x.
    let free_area = |m: &MazeMap| m.free_cells().len() as f64 * m.scale() * m.scale();
    let (s, c) = (free_area(&skull), free_area(&complex));
    assert!(
        (2.0..=3.0).contains(&(c / s)),
        "complex/skull area ratio {}",
        c / s
    );
    let medium = map("antmaze-medium");
    assert_eq!((medium.n_rows(), medium.n_cols()), (8, 8));
    let large = map("antmaze-large");
    assert_eq!((large.n_rows(), large.n_cols()), (9, 12));
    assert_eq!(large.goal_cells(), vec![(7, 9)]);
    assert_eq!(medium.goal_cells(), vec![(6, 6)]);
}

#[test]
fn cross_is_the_design_md_cross() {
    let a = Arena::builtin("cross").unwrap();
    assert_eq!(a.start(), [0.0, 0.0]);
    let walls = a.walls();
    assert_eq!(walls.len(), 12);
    assert!(walls.iter().all(|w| w.height == 1.0));
    assert_eq!(walls[0].center, [1.0, -2.5]);
    assert_eq!(walls[11].half_size, [0.5, 3.0]);
    for g in hrl_sim::CROSS_GOALS {
        assert!(
            walls.iter().all(|w| !w.contains(g, 0.5)),
            "goal {g:?} touches a wall"
        );
    }
}

#[test]
fn gear30_asset_is_the_generated_variant() {
    let file = include_str!("../../../assets/ant_gear30.xml");
    assert_eq!(ant_xml(Gear::Gear30), file);
    assert_eq!(ant_xml(Gear::Gear150).matches("gear=\"150\"").count(), 8);
    assert_eq!(file.matches("gear=\"30\"").count(), 8);
}
