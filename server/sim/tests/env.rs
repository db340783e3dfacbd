//! AntEnv behaviour: validation, resets, falls, walls, builtins.

// A failed unwrap is how a test reports failure.
#![allow(clippy::unwrap_used)]

use hrl_sim::{
    ACTION_DIM, AntEnv, Arena, BUILTIN_ARENAS, EnvConfig, Gear, MazeMap, NQ, NV, SimError, WallBox,
};
use mujoco_rs::prelude::MjtObjBase;

fn env(arena: Arena) -> AntEnv {
    AntEnv::new(EnvConfig {
        arena,
        ..EnvConfig::default()
    })
    .expect("env builds")
}

fn field_of(e: &SimError) -> &str {
    match e {
        SimError::InvalidArgument { field, .. } => field,
        other => panic!("expected InvalidArgument, got {other:?}"),
    }
}

/// Quaternion (w, x, y, z) of yaw `yaw` about z followed by a roll of π about the body x axis:
/// an ant lying on its back, heading `yaw`.
fn upside_down(yaw: f64) -> [f64; 4] {
    let (c, s) = ((yaw / 2.0).cos(), (yaw / 2.0).sin());
    // q_yaw * q_roll(π) with q_yaw = (c, 0, 0, s), q_roll = (0, 1, 0, 0).
    [0.0, c, s, 0.0]
}

fn rest_qpos(x: f64, y: f64, z: f64, quat: [f64; 4]) -> [f64; NQ] {
    let mut q = [0.0; NQ];
    q[0] = x;
    q[1] = y;
    q[2] = z;
    q[3..7].copy_from_slice(&quat);
    q
}

#[test]
fn ant_env_is_send() {
    fn assert_send<T: Send>() {}
    assert_send::<AntEnv>();
}

#[test]
fn every_builtin_loads_and_steps_from_its_start() {
    for (name, description) in BUILTIN_ARENAS {
        assert!(!description.is_empty());
        let arena = Arena::builtin(name).expect(name);
        let start = arena.start();
        let walls = arena.walls();
        let mut e = env(arena);
        let q = e.qpos();
        // Reset noise is at most 0.1 in x and y.
        assert!(
            (q[0] - start[0]).abs() <= 0.1 && (q[1] - start[1]).abs() <= 0.1,
            "{name}"
        );
        // The ant never starts inside (or within a leg of) a wall.
        assert!(walls.iter().all(|w| !w.contains(start, 0.5)), "{name}");
        // Geoms: the floor, one box per wall, and the ant's sphere and 12 capsules.
        assert_eq!(
            e.model().ffi().ngeom as usize,
            1 + walls.len() + 13,
            "{name}"
        );
        for t in 0..50 {
            let a = [((t as f64) * 0.3).sin(); ACTION_DIM];
            let out = e.step(&a).expect(name);
            assert_eq!(out.observation.low.len(), 27);
            assert_eq!(out.observation.mid.len(), 7);
            assert_eq!(out.observation.high.len(), 2);
        }
        assert_eq!(e.steps(), 50);
    }
}

#[test]
fn unknown_builtin_names_the_arena_field() {
    let err = Arena::builtin("crosss").unwrap_err();
    let msg = err.to_string();
    assert!(msg.starts_with("arena:"), "{msg}");
    assert!(msg.contains("antmaze-large"), "{msg}");
}

#[test]
fn cross_walls_are_where_design_md_says() {
    let e = env(Arena::builtin("cross").unwrap());
    let m = e.model();
    let id = m
        .name_to_id(MjtObjBase::mjOBJ_GEOM, "wall_3")
        .expect("wall_3 exists");
    // Fourth wall of DESIGN.md §5: centre (3.5, 5), half-size (0.5, 3), 1 high.
    assert_eq!(m.geom_pos()[id], [3.5, 5.0, 0.5]);
    assert_eq!(m.geom_size()[id], [0.5, 3.0, 0.5]);
}

#[test]
fn walls_block_the_ant() {
    // Torso at (-0.5, 0) sliding at 8 m/s towards -x; the cross has a wall spanning
    // x in [-2.5, -1.5], |y| <= 3.
    let q = rest_qpos(-0.5, 0.0, 0.75, [1.0, 0.0, 0.0, 0.0]);
    let mut v = [0.0; NV];
    v[0] = -8.0;
    let run = |arena: Arena| -> f64 {
        let mut e = env(arena);
        e.reset_to(&q, &v).unwrap();
        let mut min_x = f64::INFINITY;
        for _ in 0..40 {
            e.step(&[0.0; ACTION_DIM]).unwrap();
            min_x = min_x.min(e.qpos()[0]);
        }
        min_x
    };
    let free = run(Arena::Free);
    let cross = run(Arena::builtin("cross").unwrap());
    eprintln!("min torso x: free {free}, cross {cross}");
    assert!(
        free < -2.5,
        "without walls the ant should slide past x=-2.5, got {free}"
    );
    // Torso radius 0.25: its centre stays on our side of the wall face at x = -1.5.
    assert!(
        cross > -1.5 + 0.2,
        "the wall did not stop the ant: min x {cross}"
    );
}

#[test]
fn same_seed_same_reset_other_seed_other_reset() {
    let mk = |seed| {
        AntEnv::new(EnvConfig {
            seed,
            ..EnvConfig::default()
        })
        .unwrap()
    };
    let (a, b, c) = (mk(7), mk(7), mk(8));
    assert_eq!(a.qpos(), b.qpos());
    assert_eq!(a.qvel(), b.qvel());
    assert_ne!(a.qpos(), c.qpos());
    // Reset noise is Gymnasium's: |qpos - init| <= 0.1 elementwise.
    let init = rest_qpos(0.0, 0.0, 0.75, [1.0, 0.0, 0.0, 0.0]);
    assert!(a.qpos().iter().zip(init).all(|(q, i)| (q - i).abs() <= 0.1));
    // Later resets continue the stream; reseed restarts it.
    let mut a = a;
    let second = a.reset();
    assert_ne!(second.mid, b.observation().mid);
    a.reseed(7);
    a.reset();
    assert_eq!(a.qpos(), b.qpos());
}

#[test]
fn bad_actions_are_errors_naming_the_field() {
    let mut e = env(Arena::Free);
    let err = e.step(&[0.0; 7]).unwrap_err();
    assert_eq!(field_of(&err), "action");
    assert!(err.to_string().contains("expected 8"), "{err}");
    let mut a = [0.0; ACTION_DIM];
    a[3] = f64::NAN;
    assert_eq!(field_of(&e.step(&a).unwrap_err()), "action[3]");
    a[3] = 0.0;
    a[7] = f64::INFINITY;
    assert_eq!(field_of(&e.step(&a).unwrap_err()), "action[7]");
    a[7] = f64::NEG_INFINITY;
    assert_eq!(field_of(&e.step(&a).unwrap_err()), "action[7]");
    // Nothing was stepped by the failed calls.
    assert_eq!(e.steps(), 0);
    // Out-of-range but finite controls are fine (MuJoCo clamps them to [-1, 1]).
    e.step(&[5.0; ACTION_DIM]).unwrap();
}

#[test]
fn bad_states_are_errors_naming_the_field() {
    let mut e = env(Arena::Free);
    let q = rest_qpos(0.0, 0.0, 0.75, [1.0, 0.0, 0.0, 0.0]);
    let v = [0.0; NV];
    let err = e.reset_to(&q[..14], &v).unwrap_err();
    assert_eq!(field_of(&err), "qpos");
    assert!(err.to_string().contains("expected 15"), "{err}");
    assert_eq!(field_of(&e.reset_to(&q, &v[..13]).unwrap_err()), "qvel");
    let mut bad = q;
    bad[9] = f64::NAN;
    assert_eq!(field_of(&e.reset_to(&bad, &v).unwrap_err()), "qpos[9]");
    let mut badv = v;
    badv[2] = 1e300;
    assert_eq!(field_of(&e.reset_to(&q, &badv).unwrap_err()), "qvel[2]");
    // A good state still works afterwards.
    let obs = e.reset_to(&q, &v).unwrap();
    assert_eq!(obs.high, vec![0.0, 0.0]);
}

#[test]
fn upside_down_ant_is_recovered_in_place_and_counted() {
    let mut e = env(Arena::Free);
    let yaw = 0.7;
    let (x, y) = (3.0, -2.0);
    e.reset_to(&rest_qpos(x, y, 0.3, upside_down(yaw)), &[0.0; NV])
        .unwrap();
    assert!(!e.is_healthy());
    let out = e.step(&[0.0; ACTION_DIM]).unwrap();
    assert!(out.fell);
    assert_eq!((e.falls(), e.total_falls()), (1, 1));
    let q = e.qpos().to_vec();
    // Same place (one 0.05 s step of a resting ant moves it by far less than 5 cm)...
    assert!(
        (q[0] - x).hypot(q[1] - y) < 0.05,
        "moved to ({}, {})",
        q[0],
        q[1]
    );
    // ...upright at the initial height, heading kept, joints at rest, still.
    assert_eq!(q[2], hrl_sim::INIT_TORSO_Z);
    let heading = (2.0 * q[3] * q[6]).atan2(1.0 - 2.0 * q[6] * q[6]);
    assert!(
        (heading - yaw).abs() < 0.05,
        "heading {heading}, wanted {yaw}"
    );
    assert!(q[7..].iter().all(|j| *j == 0.0));
    assert!(e.qvel().iter().all(|v| *v == 0.0));
    assert!(e.is_healthy());
    assert_eq!(out.observation.high, vec![q[0], q[1]]);
    // The next steps are ordinary.
    assert!(!e.step(&[0.0; ACTION_DIM]).unwrap().fell);
    assert_eq!(e.falls(), 1);
}

#[test]
fn a_fall_in_a_maze_corner_recovers_clear_of_the_walls() {
    // An inner corner of the complex maze (walls at x = 6 and y = -4.5) where complex seeds
    // 0 and 6 ended up: torso 0.55 m and 0.7 m from the walls. The rest pose reaches 0.88 m, so
    // no heading fits there. Recovering in that very spot threw the ant up again every other
    // step (over 1000 "falls" in one exploration).
    let mut e = AntEnv::new(EnvConfig {
        arena: Arena::builtin("complex").unwrap(),
        gear: Gear::Gear30,
        ..EnvConfig::default()
    })
    .unwrap();
    let (x, y) = (6.55, -5.2);
    e.reset_to(&rest_qpos(x, y, 0.3, upside_down(0.0)), &[0.0; NV])
        .unwrap();
    assert!(e.step(&[0.0; ACTION_DIM]).unwrap().fell);
    let q = e.qpos().to_vec();
    let shift = (q[0] - x).hypot(q[1] - y);
    assert!(
        shift > 0.0 && shift <= hrl_sim::MAX_RECOVERY_SHIFT + 0.01,
        "recovered {shift} m away, at ({}, {})",
        q[0],
        q[1]
    );
    // Away from the walls, not through them.
    assert!(q[0] > x && q[1] < y, "moved to ({}, {})", q[0], q[1]);
    assert!(e.is_healthy());
    let mut falls = 0;
    for _ in 0..100 {
        falls += u32::from(e.step(&[0.0; ACTION_DIM]).unwrap().fell);
    }
    assert_eq!(falls, 0, "the recovered ant kept falling");
}

#[test]
fn stand_up_sets_a_healthy_ant_at_rest_in_place_and_counts_a_fall() {
    // Upright and healthy, but with its joints bent (a wedged ant's legs are caught, not
    // fallen): stand_up puts the rest pose where it stands and counts it as a fall.
    let mut e = env(Arena::Free);
    let (x, y) = (1.5, 2.0);
    let mut q = rest_qpos(x, y, hrl_sim::INIT_TORSO_Z, [1.0, 0.0, 0.0, 0.0]);
    for j in &mut q[7..] {
        *j = 0.4;
    }
    e.reset_to(&q, &[0.1; NV]).unwrap();
    assert!(e.is_healthy());
    let obs = e.stand_up();
    assert_eq!((e.falls(), e.total_falls()), (1, 1));
    let q = e.qpos().to_vec();
    assert_eq!((q[0], q[1], q[2]), (x, y, hrl_sim::INIT_TORSO_Z));
    assert!(q[7..].iter().all(|j| *j == 0.0));
    assert!(e.qvel().iter().all(|v| *v == 0.0));
    assert_eq!(obs.high, vec![x, y]);
    assert!(!e.step(&[0.0; ACTION_DIM]).unwrap().fell);
}

#[test]
fn too_high_is_a_fall_and_recovery_can_be_turned_off() {
    let mut e = AntEnv::new(EnvConfig {
        recover_falls: false,
        ..EnvConfig::default()
    })
    .unwrap();
    e.reset_to(&rest_qpos(1.0, 1.0, 3.0, [1.0, 0.0, 0.0, 0.0]), &[0.0; NV])
        .unwrap();
    let out = e.step(&[0.0; ACTION_DIM]).unwrap();
    assert!(out.fell);
    assert_eq!(e.falls(), 1);
    // Left as it is: still in the air.
    assert!(e.qpos()[2] > 2.0);
}

#[test]
fn contact_force_layout_and_clipping() {
    let mut e = AntEnv::new(EnvConfig {
        contact_forces: true,
        ..EnvConfig::default()
    })
    .unwrap();
    assert_eq!(e.layout().low.len(), 27 + 78);
    assert_eq!(e.layout().low[0], "torso_z");
    assert_eq!(e.layout().low[27], "torso_cfrc_torque_x");
    assert_eq!(e.layout().mid.len(), 7);
    assert_eq!(e.layout().high, vec!["torso_x", "torso_y"]);
    for _ in 0..20 {
        let o = e.step(&[1.0; ACTION_DIM]).unwrap().observation;
        assert_eq!(o.low.len(), 105);
        assert!(o.low[27..].iter().all(|f| (-1.0..=1.0).contains(f)));
    }
    let plain = env(Arena::Free);
    assert_eq!(plain.layout().low.len(), 27);
}

#[test]
fn config_is_validated_and_round_trips_through_json() {
    let bad = |cfg: EnvConfig| field_of(&AntEnv::new(cfg).unwrap_err()).to_owned();
    let d = EnvConfig::default;
    assert_eq!(
        bad(EnvConfig {
            reset_noise_scale: f64::NAN,
            ..d()
        }),
        "reset_noise_scale"
    );
    assert_eq!(
        bad(EnvConfig {
            healthy_z_range: (1.0, 0.2),
            ..d()
        }),
        "healthy_z_range"
    );
    let wall = WallBox {
        center: [0.0, f64::NAN],
        half_size: [1.0, 1.0],
        height: 1.0,
    };
    assert_eq!(
        bad(EnvConfig {
            arena: Arena::Walls {
                walls: vec![wall],
                start: [0.0, 0.0]
            },
            ..d()
        }),
        "arena.walls[0].center[1]"
    );

    assert_eq!(
        bad(EnvConfig {
            arena: Arena::Walls {
                walls: vec![WallBox {
                    center: [1.0, 0.0],
                    half_size: [1.5, 0.5],
                    height: 1.0
                }],
                start: [0.0, 0.0]
            },
            ..d()
        }),
        "arena.start"
    );

    let cfg = EnvConfig {
        arena: Arena::builtin("skull").unwrap(),
        gear: Gear::Gear30,
        seed: 3,
        ..d()
    };
    let json = serde_json::to_string(&cfg).unwrap();
    assert!(json.contains("\"gear\":30"), "{json}");
    let back: EnvConfig = serde_json::from_str(&json).unwrap();
    assert_eq!(back, cfg);
    // Deserialising validates maze maps.
    let broken = json.replace("100r001", "100r0r1");
    assert!(serde_json::from_str::<EnvConfig>(&broken).is_err());
    // Fields left out take their defaults.
    let minimal: EnvConfig = serde_json::from_str("{\"gear\": 150}").unwrap();
    assert_eq!(minimal, d());
    assert!(serde_json::from_str::<EnvConfig>("{\"gear\": 100}").is_err());
}

#[test]
fn gear_conversions() {
    assert_eq!(Gear::try_from(30).unwrap(), Gear::Gear30);
    assert_eq!(Gear::Gear150.value(), 150);
    let err = Gear::try_from(31).unwrap_err();
    assert_eq!(field_of(&err), "gear");
}

#[test]
fn user_maze_map_env_starts_at_r() {
    let rows: Vec<String> = ["1111", "1r01", "1001", "1111"]
        .iter()
        .map(|s| (*s).to_owned())
        .collect();
    let map = MazeMap::parse(&rows, 2.0, 1.0).unwrap();
    let start = map.reset_position();
    assert_eq!(start, [-1.0, 1.0]);
    let e = env(Arena::Maze(map));
    assert!((e.qpos()[0] - start[0]).abs() <= 0.1);
    assert!((e.qpos()[1] - start[1]).abs() <= 0.1);
}

#[test]
fn a_blown_up_state_is_recovered_where_the_ant_was_not_at_the_origin() {
    // Hinge velocities of 1e5 rad/s make MuJoCo's state go bad; MuJoCo then resets its data
    // (which would put the ant back at the origin). That must count as a fall, in place.
    let mut e = env(Arena::Free);
    let mut v = [0.0; NV];
    v[6] = 1e5;
    v[8] = -1e5;
    e.reset_to(&rest_qpos(5.0, 5.0, 0.75, [1.0, 0.0, 0.0, 0.0]), &v)
        .unwrap();
    let out = e.step(&[0.0; ACTION_DIM]).unwrap();
    assert!(out.fell);
    assert_eq!(&e.qpos()[..3], &[5.0, 5.0, hrl_sim::INIT_TORSO_Z]);
    assert!(e.is_healthy());
}
