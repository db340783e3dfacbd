//! Behaviour training, checkpoint/resume, library save/load and evaluation on tiny configs
//! (hidden [32, 32], batch 32, a few hundred steps): each test takes seconds.

use std::path::Path;

use anyhow::Result;
use hrl_agent::{
    BehaviourLibrary, BehaviourSpec, BehaviourTrainer, KeptPolicy, LibrarySpec, MID_DIM,
    RewardKind, Td3, Td3Config, TrainedBehaviour, evaluate,
};

fn tiny_spec() -> LibrarySpec {
    LibrarySpec {
        name: "tiny".into(),
        td3: Td3Config {
            hidden_sizes: vec![32, 32],
            batch_size: 32,
            replay_size: 10_000,
            start_steps: 200,
            update_after: 100,
            update_every: 50,
            // Short episodes, so that truncations and resets happen within the test.
            max_episode_len: 250,
            total_steps: 600,
            ..Td3Config::default()
        },
        checkpoint_every: 300,
        dynamics_samples: 150,
        curve_every: 100,
        ..LibrarySpec::default()
    }
}

fn td3_bits(td3: &Td3) -> Vec<(String, Vec<u32>)> {
    td3.tensor_names()
        .into_iter()
        .map(|n| {
            let bits = td3
                .tensor(&n)
                .expect("tensor")
                .iter()
                .map(|v| v.to_bits())
                .collect();
            (n, bits)
        })
        .collect()
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// Everything observable about a trainer's state, for bit-exact comparisons.
fn snapshot(t: &BehaviourTrainer) -> impl PartialEq + std::fmt::Debug {
    let mut replay = t.replay().clone();
    let batch = replay.sample(64).expect("sample");
    let p = t.progress();
    (
        td3_bits(t.td3()),
        t.td3().adam_steps(),
        batch,
        t.replay().len(),
        t.curve().clone(),
        t.dynamics_samples(),
        bits(t.env().qpos()),
        bits(t.env().qvel()),
        (
            p.env_steps,
            p.episodes,
            p.updates,
            p.falls,
            p.critic_loss,
            p.actor_loss,
        ),
    )
}

#[test]
fn training_is_seeded_and_records_a_curve() -> Result<()> {
    let spec = tiny_spec();
    let mut a = BehaviourTrainer::new(&spec, 0)?;
    let mut b = BehaviourTrainer::new(&spec, 0)?;
    let pa = a.train_steps(10_000)?;
    b.train_steps(600)?;
    assert!(a.is_done());
    assert_eq!(pa.env_steps, 600, "train_steps stops at total_steps");
    assert_eq!(snapshot(&a), snapshot(&b));
    // Updates: every 50 steps from step 100 on (t = 100, 150, ..., 550), 50 each.
    assert_eq!(pa.updates, 10 * 50);
    assert!(pa.critic_loss.is_some_and(f64::is_finite));
    let curve = a.curve();
    assert!(
        curve.episodes.len() >= 2,
        "episodes of at most 250 steps: {:?}",
        curve.episodes
    );
    assert!(
        curve
            .episodes
            .iter()
            .all(|e| e.length <= 250 && e.ret.is_finite())
    );
    let steps: u64 = curve.episodes.iter().map(|e| e.length).sum();
    assert!(steps <= 600 && steps > 600 - 250);
    assert_eq!(
        curve.losses.iter().map(|l| l.env_step).collect::<Vec<_>>(),
        vec![200, 300, 400, 500, 600]
    );
    // Another behaviour of the same library trains differently.
    let mut c = BehaviourTrainer::new(&spec, 1)?;
    c.train_steps(600)?;
    assert_ne!(td3_bits(a.td3()), td3_bits(c.td3()));

    // The kept s^m samples: the last 150 transitions, chained within episodes.
    let d = a.dynamics_samples();
    assert_eq!(d.len(), 150);
    assert_eq!(d.env_step, (450..600).collect::<Vec<u64>>());
    for i in 0..d.len() - 1 {
        let (next, mid) = (
            &d.next_mid[i * MID_DIM..(i + 1) * MID_DIM],
            &d.mid[(i + 1) * MID_DIM..(i + 2) * MID_DIM],
        );
        if d.episode_end[i] {
            assert_eq!(d.episode[i + 1], d.episode[i] + 1);
        } else {
            assert_eq!(next, mid, "row {i}");
            assert_eq!(d.episode[i + 1], d.episode[i]);
        }
    }
    let trained = a.finish()?;
    assert_eq!(trained.env_steps, 600);
    assert_eq!(trained.actor.len(), 6);
    assert_eq!(trained.actor[0].shape, vec![27, 32]);
    assert_eq!(trained.actor[5].shape, vec![8]);
    Ok(())
}

#[test]
fn checkpoint_and_resume_continue_bit_exactly() -> Result<()> {
    let spec = tiny_spec();
    let root = tempfile::tempdir()?;
    let dir = root.path().join("behaviour-0");
    let mut straight = BehaviourTrainer::new(&spec, 0)?;
    straight.train_steps(600)?;

    // Stop mid-episode, off the update schedule, checkpoint twice (the second replaces the
    // first), resume in a new trainer.
    let mut first = BehaviourTrainer::new(&spec, 0)?;
    first.train_steps(200)?;
    first.checkpoint(&dir)?;
    first.train_steps(133)?;
    assert!(!BehaviourTrainer::checkpoint_exists(
        &root.path().join("nothing")
    ));
    first.checkpoint(&dir)?;
    assert!(BehaviourTrainer::checkpoint_exists(&dir));
    let mut files: Vec<String> = std::fs::read_dir(&dir)?
        .map(|e| Ok(e?.file_name().to_string_lossy().into_owned()))
        .collect::<Result<_>>()?;
    files.sort();
    assert_eq!(
        files,
        [
            "checkpoint.json",
            "replay.safetensors",
            "td3.safetensors",
            "trainer.safetensors"
        ]
    );
    assert_eq!(
        std::fs::read_dir(root.path())?.count(),
        1,
        "staging directories left behind"
    );
    let mut resumed = BehaviourTrainer::resume(&spec, 0, &dir)?;
    assert_eq!(snapshot(&resumed), snapshot(&first));
    drop(first);
    resumed.train_steps(600)?;
    assert_eq!(snapshot(&resumed), snapshot(&straight));
    assert_eq!(resumed.finish()?, straight.finish()?);

    // A spec that trains differently is refused, naming the field; a longer run is accepted.
    let mut other = tiny_spec();
    other.td3.batch_size = 16;
    let err = BehaviourTrainer::resume(&other, 0, &dir).expect_err("batch size changed");
    assert!(err.to_string().contains("batch_size"), "{err}");
    let mut other = tiny_spec();
    other.gear = 30;
    let err = BehaviourTrainer::resume(&other, 0, &dir).expect_err("gear changed");
    assert!(err.to_string().contains("gear"), "{err}");
    assert!(BehaviourTrainer::resume(&spec, 1, &dir).is_err());
    let mut longer = tiny_spec();
    longer.td3.total_steps = 700;
    let mut t = BehaviourTrainer::resume(&longer, 0, &dir)?;
    assert_eq!(t.train_steps(10_000)?.env_steps, 700);
    Ok(())
}

fn two_behaviour_spec() -> LibrarySpec {
    let mut spec = tiny_spec();
    spec.td3.total_steps = 300;
    spec.behaviours = vec![
        BehaviourSpec {
            name: "+x".into(),
            v: vec![0.05, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        },
        BehaviourSpec {
            name: "diag".into(),
            v: vec![-0.03, 0.03, 0.0, 0.0, 0.0, 0.0, 0.0],
        },
    ];
    spec
}

fn train_all(spec: &LibrarySpec) -> Result<Vec<TrainedBehaviour>> {
    (0..spec.behaviours().len())
        .map(|i| {
            let mut t = BehaviourTrainer::new(spec, i)?;
            t.train_steps(u64::MAX)?;
            Ok(t.finish()?)
        })
        .collect()
}

fn act_bits(lib: &BehaviourLibrary, b: usize) -> Vec<u64> {
    let low: Vec<f64> = (0..lib.obs_dim())
        .map(|i| (i as f64 * 0.37).sin())
        .collect();
    bits(&lib.act(b, &low).expect("act"))
}

#[test]
fn library_saves_and_loads_bit_exactly() -> Result<()> {
    let spec = two_behaviour_spec();
    let trained = train_all(&spec)?;
    let lib = BehaviourLibrary::from_trained(&spec, trained.clone())?;
    let root = tempfile::tempdir()?;
    let dir = root.path().join("lib");
    lib.save(&dir)?;
    lib.save(&dir)?; // replacing an existing library works
    let back = BehaviourLibrary::load(&dir)?;
    assert_eq!(back.manifest(), lib.manifest());
    let m = back.manifest();
    assert_eq!(
        (m.name(), m.gear(), m.obs_dim, m.act_dim),
        ("tiny", 150, 27, 8)
    );
    assert_eq!(m.behaviours[1].name, "diag");
    assert_eq!(m.behaviours[1].env_steps, 300);
    assert_eq!(m.state_layout.mid.len(), 7);
    assert!(m.created.ends_with('Z'));
    for (b, t) in trained.iter().enumerate() {
        assert_eq!(back.actor(b)?, t.actor, "behaviour {b} weights");
        assert_eq!(back.dynamics(b)?, &t.dynamics);
        assert_eq!(act_bits(&back, b), act_bits(&lib, b));
    }
    assert_ne!(act_bits(&lib, 0), act_bits(&lib, 1));
    // The library's act is exactly the trainer's actor.
    let mut t = BehaviourTrainer::new(&spec, 0)?;
    t.train_steps(u64::MAX)?;
    let low: Vec<f64> = (0..27).map(|i| (i as f64 * 0.37).sin()).collect();
    let obs: Vec<f32> = low.iter().map(|&x| x as f32).collect();
    let direct: Vec<f64> = t.td3().act(&obs)?.into_iter().map(f64::from).collect();
    assert_eq!(bits(&direct), bits(&back.act(0, &low)?));
    // Bad inputs are errors naming the field.
    assert!(
        back.act(2, &low)
            .expect_err("index")
            .to_string()
            .contains("behaviour")
    );
    assert!(
        back.act(0, &low[..5])
            .expect_err("short")
            .to_string()
            .contains("low")
    );
    assert!(BehaviourLibrary::load(&root.path().join("missing")).is_err());
    assert!(BehaviourLibrary::from_trained(&spec, trained[..1].to_vec()).is_err());
    let files = std::fs::read_dir(&dir)?.count();
    assert_eq!(files, 3);
    format_version_1_is_read(&dir, &back)?;
    corrupt_manifest_is_refused(&dir)?;
    Ok(())
}

/// Rewrites `dir` (a saved `lib`) in format version 1, every row's s^m after and u64 ids,
/// and checks that it loads to the same library, that version 2 is the smaller file, and that
/// `upgrade` brings it back.
fn format_version_1_is_read(dir: &Path, lib: &BehaviourLibrary) -> Result<()> {
    use safetensors::tensor::{Dtype, TensorView};
    let path = dir.join("dynamics.safetensors");
    let v2_len = std::fs::metadata(&path)?.len();
    let mut tensors: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> = Vec::new();
    let f32s = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
    let u64s = |v: &[u64]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
    let flags = |v: &[bool]| v.iter().map(|&x| u8::from(x)).collect::<Vec<u8>>();
    for b in 0..lib.len() {
        let d = lib.dynamics(b)?;
        let n = d.len();
        assert!(
            d.episode_end[..n - 1].contains(&true),
            "the test wants a row inside the samples that does not chain"
        );
        let row = vec![n, MID_DIM];
        for (k, dtype, shape, bytes) in [
            ("mid", Dtype::F32, row.clone(), f32s(&d.mid)),
            ("next_mid", Dtype::F32, row, f32s(&d.next_mid)),
            ("terminated", Dtype::U8, vec![n], flags(&d.terminated)),
            ("episode_end", Dtype::U8, vec![n], flags(&d.episode_end)),
            ("episode", Dtype::U64, vec![n], u64s(&d.episode)),
            ("env_step", Dtype::U64, vec![n], u64s(&d.env_step)),
        ] {
            tensors.push((format!("b{b}.{k}"), dtype, shape, bytes));
        }
    }
    let views = tensors
        .iter()
        .map(|(name, dtype, shape, bytes)| {
            Ok((name.clone(), TensorView::new(*dtype, shape.clone(), bytes)?))
        })
        .collect::<Result<Vec<_>>>()?;
    std::fs::write(&path, safetensors::serialize(views, None)?)?;
    assert!(
        v2_len * 3 < std::fs::metadata(&path)?.len() * 2,
        "version 2 ({v2_len} bytes) is at least a third smaller"
    );
    let manifest = dir.join("manifest.json");
    let text = std::fs::read_to_string(&manifest)?;
    let v2 = format!("\"format_version\": {}", hrl_agent::LIBRARY_FORMAT_VERSION);
    assert!(text.contains(&v2));
    std::fs::write(&manifest, text.replace(&v2, "\"format_version\": 1"))?;
    let v1 = BehaviourLibrary::load(dir)?;
    for b in 0..lib.len() {
        assert_eq!(v1.dynamics(b)?, lib.dynamics(b)?, "behaviour {b}");
        assert_eq!(v1.actor(b)?, lib.actor(b)?);
    }
    // The upgrade writes version 2 again and keeps the directory's other files.
    std::fs::create_dir(dir.join("dynamics"))?;
    std::fs::write(dir.join("dynamics/manifest.json"), "{}")?;
    assert_eq!(BehaviourLibrary::upgrade(dir)?, 1);
    assert_eq!(std::fs::metadata(&path)?.len(), v2_len);
    assert_eq!(
        std::fs::read_to_string(dir.join("dynamics/manifest.json"))?,
        "{}"
    );
    assert_eq!(
        BehaviourLibrary::upgrade(dir)?,
        hrl_agent::LIBRARY_FORMAT_VERSION
    );
    let v2 = BehaviourLibrary::load(dir)?;
    assert_eq!(v2.manifest(), lib.manifest());
    for b in 0..lib.len() {
        assert_eq!(v2.dynamics(b)?, lib.dynamics(b)?, "behaviour {b}");
    }
    std::fs::remove_dir_all(dir.join("dynamics"))?;
    Ok(())
}

#[test]
fn a_kept_policy_is_the_one_the_library_holds() -> Result<()> {
    let spec = two_behaviour_spec();
    let mut t = BehaviourTrainer::new(&spec, 0)?;
    t.train_steps(150)?;
    let evaluation = t.record_evaluation(2, 20, 3, 150, t.train_secs())?;
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("kept.safetensors");
    KeptPolicy {
        evaluation,
        actor: t.actor()?,
    }
    .save(&path)?;
    let kept_actor = t.actor()?;
    t.train_steps(u64::MAX)?;
    let last = t.finish()?;
    assert_ne!(
        last.actor, kept_actor,
        "training went on after the snapshot"
    );
    let kept = KeptPolicy::load(&path)?.expect("saved");
    // Judged on its own, the kept policy does what the trainer's did when it was kept.
    let again = kept.evaluate(&spec, &last.spec, 2, 20, 3)?;
    assert_eq!(
        (
            again.falls,
            again.progress_mean.to_bits(),
            again.drift_mean.to_bits()
        ),
        (
            kept.evaluation.falls,
            kept.evaluation.progress.to_bits(),
            kept.evaluation.drift.to_bits()
        )
    );
    let with_kept = last.clone().with_kept(kept);
    assert_eq!(with_kept.actor, kept_actor);
    assert_eq!(with_kept.policy_env_step, Some(150));
    assert_eq!(last.policy_env_step, None);
    let other = BehaviourTrainer::new(&spec, 1)?;
    let lib = BehaviourLibrary::from_trained(
        &spec,
        vec![with_kept, {
            let mut o = other;
            o.train_steps(u64::MAX)?;
            o.finish()?
        }],
    )?;
    lib.save(&dir.path().join("lib"))?;
    let back = BehaviourLibrary::load(&dir.path().join("lib"))?;
    assert_eq!(back.actor(0)?, kept_actor);
    assert_eq!(back.manifest().behaviours[0].policy_env_step, Some(150));
    assert_eq!(back.manifest().behaviours[1].policy_env_step, None);
    // The curve and counters stay those of the whole training.
    assert_eq!(back.manifest().behaviours[0].env_steps, 300);
    Ok(())
}

fn corrupt_manifest_is_refused(dir: &Path) -> Result<()> {
    let path = dir.join("manifest.json");
    let text = std::fs::read_to_string(&path)?;
    std::fs::write(
        &path,
        text.replace(
            &format!("\"format_version\": {}", hrl_agent::LIBRARY_FORMAT_VERSION),
            "\"format_version\": 99",
        ),
    )?;
    assert!(std::fs::read_to_string(&path)?.contains("\"format_version\": 99"));
    let err = BehaviourLibrary::load(dir).expect_err("future format");
    assert!(err.to_string().contains("format_version"), "{err}");
    Ok(())
}

#[test]
fn evaluation_runs_on_a_tiny_library() -> Result<()> {
    let spec = two_behaviour_spec();
    let lib = BehaviourLibrary::from_trained(&spec, train_all(&spec)?)?;
    let evals = evaluate(&lib, 2, 40, 3)?;
    assert_eq!(evals.len(), 2);
    for (e, b) in evals.iter().zip(spec.behaviours()) {
        assert_eq!(e.name, b.name);
        assert_eq!((e.rollouts, e.steps, e.per_rollout.len()), (2, 40, 2));
        for v in [
            e.progress_mean,
            e.progress_std,
            e.drift_mean,
            e.heading_change_mean_deg,
        ] {
            assert!(v.is_finite(), "{e:?}");
        }
        assert!(e.progress_std >= 0.0 && e.drift_mean >= 0.0);
        // 40 steps of 0.05 s cannot carry the ant further than a few metres.
        assert!(
            e.per_rollout
                .iter()
                .all(|r| r.displacement[0].hypot(r.displacement[1]) < 5.0)
        );
    }
    assert!((evals[0].commanded_distance - 2.0).abs() < 1e-12);
    assert_eq!(
        evaluate(&lib, 2, 40, 3)?,
        evals,
        "evaluation is deterministic"
    );
    assert!(
        evaluate(&lib, 0, 40, 3)
            .expect_err("no rollouts")
            .to_string()
            .contains("rollouts")
    );
    Ok(())
}

#[test]
fn shipped_configs_parse_and_validate() -> Result<()> {
    for (file, gear, speed, behaviours) in [
        ("behaviours-gear150.json", 150, 0.05, 4),
        ("behaviours-gear30.json", 30, 0.025, 4),
        ("behaviours-gear150-shared4.json", 150, 0.05, 4),
        ("behaviours-gear150-shared8.json", 150, 0.05, 8),
        ("behaviours-gear150-shared8-fp.json", 150, 0.05, 8),
        ("behaviours-gear150-shared8-ms1.json", 150, 0.05, 8),
        ("behaviours-gear30-shared4.json", 30, 0.025, 4),
        ("behaviours-gear30-shared8.json", 30, 0.025, 8),
    ] {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../configs")
            .join(file);
        let spec: LibrarySpec = serde_json::from_str(&std::fs::read_to_string(&path)?)?;
        spec.validate()?;
        assert_eq!((spec.gear, spec.speed), (gear, speed), "{file}");
        // The paper's TD3 table except the schedule: 25K random steps (not 1e5) and fewer
        // steps in all, which the progress reward needs (notes/runs/reward-study-session2.md).
        assert_eq!(
            Td3Config {
                start_steps: Td3Config::default().start_steps,
                total_steps: Td3Config::default().total_steps,
                ..spec.td3.clone()
            },
            Td3Config::default(),
            "{file}: the paper's TD3 values"
        );
        assert_eq!(spec.td3.start_steps, 25_000, "{file}");
        assert!(
            matches!(
                spec.reward,
                RewardKind::Progress {
                    max_speed: Some(_),
                    ..
                }
            ),
            "{file}: {:?}",
            spec.reward
        );
        assert_eq!(spec.behaviours().len(), behaviours, "{file}");
    }
    Ok(())
}

#[test]
fn trainer_is_send() {
    fn check<T: Send>() {}
    check::<BehaviourTrainer>();
}
