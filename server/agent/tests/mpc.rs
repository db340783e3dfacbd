//! MPC over behaviour sequences with hand-made and small trained dynamics models.

use anyhow::{Result, ensure};
use hrl_agent::MID_DIM;
use hrl_agent::{
    AgentError, DynamicsConfig, DynamicsModel, DynamicsSet, MidTrajectory, Mpc, MpcConfig, Sampler,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const ORIGIN: [f64; MID_DIM] = [0.0, 0.0, 0.6, 1.0, 0.0, 0.0, 0.0];

fn delta(dx: f64, dy: f64) -> [f64; MID_DIM] {
    [dx, dy, 0.0, 0.0, 0.0, 0.0, 0.0]
}

/// Four constant models: +x, -x, +y, -y by 1 per prediction.
fn compass() -> Result<DynamicsSet> {
    let cfg = DynamicsConfig {
        hidden_sizes: vec![8],
        ..DynamicsConfig::default()
    };
    let models = [
        ("+x", 1.0, 0.0),
        ("-x", -1.0, 0.0),
        ("+y", 0.0, 1.0),
        ("-y", 0.0, -1.0),
    ]
    .iter()
    .map(|&(n, dx, dy)| DynamicsModel::constant(n, &delta(dx, dy), &cfg))
    .collect::<hrl_agent::Result<Vec<_>>>()?;
    Ok(DynamicsSet::new(models)?)
}

fn mpc(sampler: Sampler, horizon: usize, seed: u64) -> Result<Mpc> {
    Ok(Mpc::new(&MpcConfig {
        sampler,
        horizon,
        seed,
        ..MpcConfig::default()
    })?)
}

#[test]
fn picks_the_obviously_right_behaviour() -> Result<()> {
    let set = compass()?;
    let cases = [
        ([5.0, 0.0], 0),
        ([-5.0, 0.0], 1),
        ([0.0, 5.0], 2),
        ([0.3, -7.0], 3),
    ];
    let mut m = mpc(Sampler::Exhaustive, 2, 1)?;
    for (goal, want) in cases {
        let d = m.decide(&set, &ORIGIN, &goal)?;
        assert_eq!(d.behaviour, want, "goal {goal:?}: {d:?}");
        let p = &d.predicted_displacement;
        let want_p = [[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]][want];
        assert!(
            (p[0] - want_p[0]).abs() < 1e-6 && (p[1] - want_p[1]).abs() < 1e-6,
            "{p:?}"
        );
    }
    // The paper's sampler draws 16 of the 16 sequences with replacement: it is right whenever a
    // sequence starting with the right behaviour is drawn, 1 - (3/4)^16 = 99% of decisions.
    let mut right = 0;
    let trials: u64 = 200;
    for seed in 0..trials / 4 {
        let mut m = mpc(Sampler::Uniform, 2, seed)?;
        for (goal, want) in cases {
            right += u64::from(m.decide(&set, &ORIGIN, &goal)?.behaviour == want);
        }
    }
    eprintln!("uniform K=16: {right} of {trials} decisions right");
    ensure!(right >= trials * 95 / 100, "{right} of {trials}");
    Ok(())
}

#[test]
fn exhaustive_finds_the_optimal_sequence_with_4_plus_16_evaluations() -> Result<()> {
    let set = compass()?;
    let mut m = mpc(Sampler::Exhaustive, 2, 0)?;
    // (1, 1) is reached exactly by +x then +y or +y then +x; ties go to the first, [0, 2].
    let d = m.decide(&set, &ORIGIN, &[1.0, 1.0])?;
    assert_eq!(d.sequence, vec![0, 2]);
    assert!(d.cost < 1e-10, "{d:?}");
    assert_eq!(d.candidates, 16);
    assert_eq!(d.evaluations, 4 + 16);
    assert!((d.predicted_final[0] - 1.0).abs() < 1e-6 && (d.predicted_final[1] - 1.0).abs() < 1e-6);
    // Horizon 3: 4 + 16 + 64 rows for 64 sequences; (2, -1) needs +x +x -y in some order.
    let mut m3 = mpc(Sampler::Exhaustive, 3, 0)?;
    let d = m3.decide(&set, &ORIGIN, &[2.0, -1.0])?;
    assert_eq!((d.candidates, d.evaluations), (64, 4 + 16 + 64));
    assert_eq!(d.sequence, vec![0, 0, 3]);
    Ok(())
}

#[test]
fn uniform_sampler_is_seeded_and_never_beats_exhaustive() -> Result<()> {
    let set = compass()?;
    let goals: Vec<[f64; 2]> = {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        (0..30)
            .map(|_| [rng.random_range(-3.0..3.0), rng.random_range(-3.0..3.0)])
            .collect()
    };
    let run = |seed| -> Result<Vec<(Vec<usize>, f64, usize)>> {
        let mut m = mpc(Sampler::Uniform, 2, seed)?;
        goals
            .iter()
            .map(|g| {
                let d = m.decide(&set, &ORIGIN, g)?;
                Ok((d.sequence, d.cost, d.evaluations))
            })
            .collect()
    };
    let a = run(5)?;
    assert_eq!(a, run(5)?, "same seed, same decisions");
    assert_ne!(a, run(6)?, "another seed samples other sequences");
    let mut ex = mpc(Sampler::Exhaustive, 2, 0)?;
    let mut worse = 0;
    for (g, (_, cost, evals)) in goals.iter().zip(&a) {
        let best = ex.decide(&set, &ORIGIN, g)?.cost;
        ensure!(
            *cost >= best - 1e-9,
            "uniform {cost} below exhaustive {best}"
        );
        worse += usize::from(*cost > best + 1e-9);
        // 16 samples share the 4 first-step predictions; the second level has at most 4 parents.
        assert!(*evals <= 4 + 16 && *evals >= 4 + 4, "{evals}");
    }
    eprintln!(
        "uniform K=16 missed the exhaustive optimum on {worse} of {} goals",
        goals.len()
    );
    Ok(())
}

/// Along a straight run the goal barely moves between decisions: once the uniform sampler has
/// drawn the best sequence, a warm start keeps it, where K fresh samples miss it about a third
/// of the time ((15/16)^16 = 36 %).
#[test]
fn a_warm_start_keeps_the_best_sequence_once_drawn() -> Result<()> {
    let set = compass()?;
    let goal = [5.0, 0.3];
    let optimum = mpc(Sampler::Exhaustive, 2, 0)?
        .decide(&set, &ORIGIN, &goal)?
        .cost;
    let misses = |warm_start: bool| -> Result<(usize, Vec<usize>)> {
        let mut m = Mpc::new(&MpcConfig {
            seed: 9,
            warm_start,
            ..MpcConfig::default()
        })?;
        let mut missed = 0;
        let mut candidates = Vec::new();
        for _ in 0..200 {
            let d = m.decide(&set, &ORIGIN, &goal)?;
            missed += usize::from(d.cost > optimum + 1e-9);
            candidates.push(d.candidates);
        }
        Ok((missed, candidates))
    };
    let (cold, cold_candidates) = misses(false)?;
    let (warm, warm_candidates) = misses(true)?;
    eprintln!("best sequence missed in 200 decisions: {cold} cold, {warm} warm");
    ensure!((40..=110).contains(&cold), "cold misses {cold}");
    // Only decisions before the first draw of the best sequence can miss it.
    ensure!(warm <= 3, "warm misses {warm}");
    ensure!(cold_candidates.iter().all(|&c| c == 16));
    ensure!(warm_candidates[0] == 16 && warm_candidates[1..].iter().all(|&c| c == 17));
    // Reseeding forgets the last best sequence, so a reseeded run repeats itself.
    let mut m = Mpc::new(&MpcConfig {
        warm_start: true,
        ..MpcConfig::default()
    })?;
    let first = m.decide(&set, &ORIGIN, &goal)?;
    m.decide(&set, &ORIGIN, &goal)?;
    m.reseed(0);
    ensure!(m.decide(&set, &ORIGIN, &goal)? == first);
    Ok(())
}

#[test]
fn batched_costs_equal_chaining_single_predictions() -> Result<()> {
    // Three small trained models with state-dependent changes.
    let cfg = DynamicsConfig {
        hidden_sizes: vec![32, 32],
        epochs: 5,
        ..DynamicsConfig::default()
    };
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut trajs = Vec::new();
    for b in 0..3 {
        let mut t = MidTrajectory::new(MID_DIM);
        for k in 0..10 {
            let yaw: f64 = rng.random_range(-3.0..3.0);
            let mut s = [
                0.0,
                0.0,
                0.6,
                (yaw / 2.0).cos(),
                0.0,
                0.0,
                (yaw / 2.0).sin(),
            ];
            for i in 0..20 {
                t.push(&s, i == 0)?;
                s[0] += 0.1 * (b as f64 - 1.0) + 0.05 * s[6];
                s[1] += 0.02 * k as f64 * s[3];
                let yaw = 2.0 * s[6].atan2(s[3]) + 0.01 * b as f64;
                s[3] = (yaw / 2.0).cos();
                s[6] = (yaw / 2.0).sin();
            }
        }
        trajs.push(t);
    }
    let set = DynamicsSet::train(&["a".into(), "b".into(), "c".into()], &trajs, &cfg)?;
    let m = mpc(Sampler::Exhaustive, 2, 0)?;
    let start = [0.3, -0.2, 0.58, 0.9, 0.1, -0.1, 0.4];
    let goal = [1.0, 0.5];
    let seqs: Vec<Vec<usize>> = (0..3)
        .flat_map(|a| (0..3).map(move |b| vec![a, b]))
        .collect();
    let costs = m.sequence_costs(&set, &start, &goal, &seqs)?;
    for (seq, cost) in seqs.iter().zip(&costs) {
        let mut s = start.to_vec();
        for &b in seq {
            s = set.predict(b, &s)?;
        }
        let manual = (goal[0] - s[0]).powi(2) + (goal[1] - s[1]).powi(2);
        ensure!(
            (manual - cost).abs() <= 1e-5 * manual.max(1.0),
            "{seq:?}: {cost} vs {manual}"
        );
    }
    // The decision is the arg-min of those costs.
    let d = mpc(Sampler::Exhaustive, 2, 0)?.decide(&set, &start, &goal)?;
    let best = costs.iter().cloned().fold(f64::INFINITY, f64::min);
    ensure!(
        (d.cost - best).abs() <= 1e-9 * best.max(1.0),
        "{} vs {best}",
        d.cost
    );
    Ok(())
}

#[test]
fn bad_config_and_input_are_errors_naming_the_field() -> Result<()> {
    let field_of = |cfg: MpcConfig| match Mpc::new(&cfg) {
        Err(AgentError::InvalidConfig { field, .. }) => field,
        other => panic!("expected a config error, got {other:?}"),
    };
    let d = MpcConfig::default;
    assert_eq!(field_of(MpcConfig { horizon: 0, ..d() }), "horizon");
    assert_eq!(field_of(MpcConfig { samples: 0, ..d() }), "samples");
    assert_eq!(
        field_of(MpcConfig {
            cost_dims: vec![0, 7],
            ..d()
        }),
        "cost_dims"
    );
    assert_eq!(
        field_of(MpcConfig {
            cost_dims: vec![],
            ..d()
        }),
        "cost_dims"
    );
    let set = compass()?;
    let mut big = mpc(Sampler::Exhaustive, 9, 0)?; // 4^9 sequences
    assert!(matches!(
        big.decide(&set, &ORIGIN, &[1.0, 1.0]),
        Err(AgentError::InvalidConfig {
            field: "horizon",
            ..
        })
    ));
    let mut m = mpc(Sampler::Uniform, 2, 0)?;
    assert!(matches!(
        m.decide(&set, &ORIGIN, &[1.0]),
        Err(AgentError::BadInput { field: "goal", .. })
    ));
    assert!(matches!(
        m.decide(&set, &[0.0; 3], &[1.0, 1.0]),
        Err(AgentError::BadInput { field: "mid", .. })
    ));
    assert!(matches!(
        m.sequence_costs(&set, &ORIGIN, &[1.0, 1.0], &[vec![0, 4]]),
        Err(AgentError::BadInput {
            field: "sequences",
            ..
        })
    ));
    // Defaults are the paper's: H = 2, K = 16, uniform, x-y.
    let cfg: MpcConfig = serde_json::from_str("{}")?;
    assert_eq!(
        (cfg.horizon, cfg.samples, cfg.sampler),
        (2, 16, Sampler::Uniform)
    );
    assert_eq!(cfg.cost_dims, vec![0, 1]);
    let cfg: MpcConfig = serde_json::from_str(r#"{"sampler": "exhaustive"}"#)?;
    assert_eq!(cfg.sampler, Sampler::Exhaustive);
    Ok(())
}
