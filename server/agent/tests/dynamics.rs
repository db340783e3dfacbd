//! Behaviour dynamics: learning known maps, segment handling, save/load, config errors.

use anyhow::{Result, ensure};
use hrl_agent::MID_DIM;
use hrl_agent::{
    AgentError, DynamicsConfig, DynamicsModel, DynamicsSamples, DynamicsSet, MidTrajectory,
    MidTransition, TranslationFrame,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn yaw_state(x: f64, y: f64, z: f64, yaw: f64) -> [f64; MID_DIM] {
    [x, y, z, (yaw / 2.0).cos(), 0.0, 0.0, (yaw / 2.0).sin()]
}

/// Segments of `len` states at a random heading and height each; every step moves x-y by
/// `velocity(state)`, orientation and height stay put. Segment `k` starts at `(1000 k, 0)` so
/// that a pair crossing a boundary would carry a 1000 m jump.
fn synthetic(
    segments: usize,
    len: usize,
    seed: u64,
    velocity: impl Fn(&[f64; MID_DIM]) -> [f64; 2],
) -> MidTrajectory {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut t = MidTrajectory::new(MID_DIM);
    for k in 0..segments {
        let yaw = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
        let z = rng.random_range(0.5..0.7);
        let mut s = yaw_state(1000.0 * k as f64, 0.0, z, yaw);
        for i in 0..len {
            t.push(&s, i == 0).expect("push");
            let v = velocity(&s);
            s[0] += v[0];
            s[1] += v[1];
        }
    }
    t
}

fn small(cfg_frame: TranslationFrame) -> DynamicsConfig {
    DynamicsConfig {
        hidden_sizes: vec![64, 64],
        epochs: 150,
        batch_size: 128,
        translation_frame: cfg_frame,
        ..DynamicsConfig::default()
    }
}

#[test]
fn learns_a_known_linear_map_of_the_state() -> Result<()> {
    // Δxy per step, linear in (z, qw, qz): the map the network must recover.
    let velocity = |s: &[f64; MID_DIM]| [0.1 + 0.2 * s[6], -0.05 + 0.3 * (s[2] - 0.6) + 0.1 * s[3]];
    let traj = synthetic(100, 40, 1, velocity);
    let model = DynamicsModel::train("linear", &traj, &small(TranslationFrame::World), 7)?;
    let r = model.report();
    // 100 segments of 40 states: 37 pairs each; 10% held out at the end, L = 3 dropped before it.
    assert_eq!(r.states, 4000);
    assert_eq!(r.segments, 100);
    assert_eq!(r.heldout_pairs, 370);
    assert_eq!(r.train_pairs, 3700 - 370 - 3);
    let err = r.heldout_xy_error_mean.expect("held-out error");
    let p95 = r.heldout_xy_error_p95.expect("p95");
    let base = r.heldout_xy_baseline_mean.expect("baseline");
    eprintln!(
        "linear map: held-out xy error mean {err:.4} m, p95 {p95:.4} m, baseline {base:.4} m"
    );
    ensure!(
        base > 0.1,
        "the map must vary over the data (baseline {base})"
    );
    ensure!(
        err < 0.02 && err < base / 10.0,
        "held-out error {err} (baseline {base})"
    );
    ensure!(p95 < 0.05, "p95 {p95}");
    // A fresh state is predicted by the same map, whatever its absolute x-y (not an input).
    let s = yaw_state(-40.0, 25.0, 0.62, 0.7);
    let p = model.predict(&s)?;
    let v = velocity(&s);
    let (ex, ey) = (p[0] - (s[0] + 3.0 * v[0]), p[1] - (s[1] + 3.0 * v[1]));
    ensure!(ex.hypot(ey) < 0.05, "prediction {p:?} off by ({ex}, {ey})");
    // Orientation and height do not change in the data.
    for d in 2..MID_DIM {
        ensure!((p[d] - s[d]).abs() < 0.02, "dim {d}: {} vs {}", p[d], s[d]);
    }
    Ok(())
}

#[test]
fn heading_frame_makes_a_body_frame_walker_constant() -> Result<()> {
    // Walks 0.1 m per step along its own heading: in the heading frame the change is constant.
    let velocity = |s: &[f64; MID_DIM]| {
        let yaw = 2.0 * s[6].atan2(s[3]);
        [0.1 * yaw.cos(), 0.1 * yaw.sin()]
    };
    let traj = synthetic(30, 20, 2, velocity);
    let cfg = DynamicsConfig {
        epochs: 60,
        ..small(TranslationFrame::Heading)
    };
    let model = DynamicsModel::train("walker", &traj, &cfg, 0)?;
    let err = model
        .report()
        .heldout_xy_error_mean
        .expect("held-out error");
    eprintln!("heading frame: held-out xy error {err:.5} m");
    ensure!(err < 0.01, "held-out error {err}");
    // A heading never seen exactly: still 0.3 m along it.
    let s = yaw_state(5.0, 5.0, 0.6, 2.5);
    let p = model.predict(&s)?;
    ensure!((p[0] - (5.0 + 0.3 * 2.5f64.cos())).abs() < 0.02, "{p:?}");
    ensure!((p[1] - (5.0 + 0.3 * 2.5f64.sin())).abs() < 0.02, "{p:?}");
    Ok(())
}

#[test]
fn transitions_break_segments_at_episode_ends_falls_and_gaps() -> Result<()> {
    let s = |x: f64| yaw_state(x, 0.0, 0.6, 0.0);
    let states: Vec<[f64; MID_DIM]> = (0..12).map(|i| s(i as f64)).collect();
    let tr = |a: usize, b: usize, done: bool, fell: bool| MidTransition {
        mid: &states[a],
        next_mid: &states[b],
        done,
        fell,
    };
    let t = MidTrajectory::from_transitions(
        MID_DIM,
        [
            tr(0, 1, false, false),
            tr(1, 2, false, false),
            tr(2, 3, true, false), // episode end: 0..=3 is one segment
            tr(4, 5, false, false),
            tr(5, 6, false, true), // fall: dropped, a new segment starts at 6
            tr(6, 7, false, false),
            tr(8, 9, false, false), // gap: 8 != 7
            tr(9, 10, false, false),
        ],
    )?;
    let xs: Vec<f64> = (0..t.len()).map(|i| t.state(i)[0]).collect();
    assert_eq!(
        xs,
        vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0]
    );
    let starts: Vec<usize> = (0..t.len()).filter(|&i| t.starts_segment(i)).collect();
    assert_eq!(starts, vec![0, 4, 6, 8]);
    assert_eq!(t.pairs(2), vec![(0, 2), (1, 3), (8, 10)]);

    // The same from the trainer's samples (f32 columns).
    let mut samples = DynamicsSamples::default();
    for (a, b, end, fell) in [
        (0, 1, false, false),
        (1, 2, true, true),
        (3, 4, false, false),
        (4, 5, false, false),
    ] {
        samples.mid.extend(states[a].iter().map(|&v| v as f32));
        samples.next_mid.extend(states[b].iter().map(|&v| v as f32));
        samples.terminated.push(fell);
        samples.episode_end.push(end);
        samples.episode.push(0);
        samples.env_step.push(0);
    }
    let t = MidTrajectory::from_samples(&samples)?;
    let xs: Vec<f64> = (0..t.len()).map(|i| t.state(i)[0]).collect();
    assert_eq!(xs, vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0]);
    assert_eq!(t.segments(), 3);
    Ok(())
}

#[test]
fn pairs_never_cross_a_boundary_in_training() -> Result<()> {
    // Segments 1000 m apart: one crossing pair would dominate the targets' spread.
    let traj = synthetic(20, 10, 3, |_| [0.05, 0.0]);
    let cfg = DynamicsConfig {
        epochs: 40,
        ..small(TranslationFrame::World)
    };
    let model = DynamicsModel::train("const", &traj, &cfg, 0)?;
    let r = model.report();
    assert_eq!(r.train_pairs + r.heldout_pairs + 3, 20 * 7);
    assert!((r.mean_xy_change[0] - 0.15).abs() < 1e-12 && r.mean_xy_change[1].abs() < 1e-12);
    let err = r.heldout_xy_error_mean.expect("held-out error");
    ensure!(err < 0.01, "held-out error {err}");
    Ok(())
}

#[test]
fn training_stops_at_the_update_after_stop_says_so() -> Result<()> {
    let traj = synthetic(20, 10, 3, |_| [0.05, 0.0]);
    let cfg = DynamicsConfig {
        epochs: 1000,
        ..small(TranslationFrame::World)
    };
    let asked = std::cell::Cell::new(0_u32);
    let stop = || {
        asked.set(asked.get() + 1);
        asked.get() > 5
    };
    match DynamicsModel::train_until("const", &traj, &cfg, 0, &stop) {
        Err(hrl_agent::AgentError::Cancelled) => {}
        other => panic!(
            "expected Cancelled, got {:?}",
            other.map(|m| m.report().clone())
        ),
    }
    assert_eq!(asked.get(), 6, "stop is asked before every update");
    Ok(())
}

fn tiny_set() -> Result<DynamicsSet> {
    let cfg = DynamicsConfig {
        hidden_sizes: vec![16, 16],
        epochs: 3,
        ..DynamicsConfig::default()
    };
    let a = synthetic(5, 20, 4, |s| [0.1 * s[3], 0.02]);
    let b = synthetic(5, 20, 5, |s| [-0.1, 0.05 * s[6]]);
    Ok(DynamicsSet::train(
        &["a".into(), "b".into()],
        &[a, b],
        &cfg,
    )?)
}

#[test]
fn save_and_load_round_trip_bit_exactly() -> Result<()> {
    let set = tiny_set()?;
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("dyn");
    set.save(&path)?;
    let back = DynamicsSet::load(&path)?;
    assert_eq!(back.len(), 2);
    for (m, n) in set.models().iter().zip(back.models()) {
        assert_eq!(m.name(), n.name());
        assert_eq!(m.seed(), n.seed());
        assert_eq!(m.report(), n.report());
        let (p, q) = (m.parameters()?, n.parameters()?);
        assert_eq!(p.len(), q.len());
        for ((na, sa, da), (nb, sb, db)) in p.iter().zip(&q) {
            assert_eq!((na, sa), (nb, sb));
            let bits = |d: &[f32]| d.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(da), bits(db), "tensor {na}");
        }
    }
    let mut m = set.manifest();
    let mut n = back.manifest();
    m.weights_hash.clear();
    n.weights_hash.clear();
    assert_eq!(m, n);
    let s = yaw_state(1.0, 2.0, 0.6, 0.3);
    let bits = |v: Vec<f64>| v.into_iter().map(f64::to_bits).collect::<Vec<_>>();
    assert_eq!(bits(set.predict_all(&s)?), bits(back.predict_all(&s)?));

    // Weights from another save next to this manifest are refused, naming the file.
    let other_dir = dir.path().join("other");
    let other_cfg = DynamicsConfig {
        hidden_sizes: vec![16, 16],
        epochs: 1,
        seed: 9,
        ..DynamicsConfig::default()
    };
    let a = synthetic(5, 20, 4, |_| [0.1, 0.0]);
    let b = synthetic(5, 20, 5, |_| [0.0, 0.1]);
    DynamicsSet::train(&["a".into(), "b".into()], &[a, b], &other_cfg)?.save(&other_dir)?;
    std::fs::copy(
        other_dir.join("dynamics.safetensors"),
        path.join("dynamics.safetensors"),
    )?;
    let err = DynamicsSet::load(&path).expect_err("mismatched files must be refused");
    assert!(matches!(err, AgentError::Checkpoint { .. }), "{err}");
    assert!(err.to_string().contains("does not match"), "{err}");
    // No temporary files are left behind.
    let names: Vec<String> = std::fs::read_dir(&path)?
        .map(|e| e.map(|e| e.file_name().to_string_lossy().into_owned()))
        .collect::<std::io::Result<_>>()?;
    assert_eq!(names.len(), 2, "{names:?}");
    Ok(())
}

#[test]
fn bad_config_and_input_are_errors_naming_the_field() -> Result<()> {
    let traj = synthetic(2, 10, 0, |_| [0.1, 0.0]);
    let field_of = |cfg: DynamicsConfig| match DynamicsModel::train("x", &traj, &cfg, 0) {
        Err(AgentError::InvalidConfig { field, .. }) => field,
        other => panic!("expected a config error, got {other:?}"),
    };
    let d = DynamicsConfig::default;
    assert_eq!(
        field_of(DynamicsConfig {
            time_scale: 0,
            ..d()
        }),
        "time_scale"
    );
    assert_eq!(
        field_of(DynamicsConfig {
            input_dims: vec![2, 9],
            ..d()
        }),
        "input_dims"
    );
    assert_eq!(
        field_of(DynamicsConfig {
            input_dims: vec![3, 3],
            ..d()
        }),
        "input_dims"
    );
    assert_eq!(field_of(DynamicsConfig { lr: -1.0, ..d() }), "lr");
    assert_eq!(
        field_of(DynamicsConfig {
            holdout_fraction: 1.5,
            ..d()
        }),
        "holdout_fraction"
    );
    assert_eq!(
        field_of(DynamicsConfig {
            batch_size: 0,
            ..d()
        }),
        "batch_size"
    );
    // Too short: 3 states, no pair 3 steps apart.
    let short = synthetic(1, 3, 0, |_| [0.1, 0.0]);
    match DynamicsModel::train("x", &short, &d(), 0) {
        Err(AgentError::BadInput { field, .. }) => assert_eq!(field, "trajectory"),
        other => panic!("expected a bad-input error, got {other:?}"),
    }
    let mut t = MidTrajectory::new(MID_DIM);
    assert!(matches!(
        t.push(&[0.0; 3], true),
        Err(AgentError::BadInput { field: "mid", .. })
    ));
    assert!(matches!(
        t.push(&[f64::NAN; MID_DIM], true),
        Err(AgentError::BadInput { field: "mid", .. })
    ));
    // Unknown config keys are refused; defaults are the paper's.
    assert!(serde_json::from_str::<DynamicsConfig>(r#"{"hidden": [3]}"#).is_err());
    let cfg: DynamicsConfig = serde_json::from_str("{}")?;
    assert_eq!(cfg.hidden_sizes, vec![256, 256]);
    assert_eq!(cfg.time_scale, 3);
    Ok(())
}
