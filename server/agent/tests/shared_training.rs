//! Shared-buffer training of a whole library on tiny configs: thread-count independence,
//! bit-exact resume, the schedule, eight directions.

use anyhow::Result;
use hrl_agent::{BehaviourLibrary, LibrarySpec, SharedTrainer, Td3, Td3Config, Training, evaluate};

fn tiny_shared_spec(directions: u32) -> LibrarySpec {
    LibrarySpec {
        name: "tiny-shared".into(),
        directions,
        training: Training::Shared {
            updates_per_step: 2,
        },
        td3: Td3Config {
            hidden_sizes: vec![32, 32],
            batch_size: 32,
            replay_size: 10_000,
            // Global counts: the first 400 transitions of the buffer are random.
            start_steps: 400,
            update_after: 200,
            update_every: 50,
            max_episode_len: 120,
            total_steps: 300,
            ..Td3Config::default()
        },
        checkpoint_every: 600,
        dynamics_samples: 100,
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

fn snapshot(t: &SharedTrainer) -> impl PartialEq + std::fmt::Debug {
    (
        t.env_steps(),
        t.replay_len(),
        t.learners()
            .iter()
            .map(|l| {
                let p = l.progress();
                (
                    td3_bits(l.td3()),
                    l.curve().clone(),
                    l.dynamics_samples(),
                    (p.env_steps, p.episodes, p.updates, p.falls, p.critic_loss),
                )
            })
            .collect::<Vec<_>>(),
    )
}

#[test]
fn shared_training_is_thread_independent_and_resumes_bit_exactly() -> Result<()> {
    let spec = tiny_shared_spec(4);
    let mut straight = SharedTrainer::new(&spec)?;
    let p = straight.train_steps(u64::MAX)?;
    assert!(straight.is_done());
    assert_eq!(straight.env_steps(), 4 * 300);
    assert_eq!(straight.replay_len(), 1200);
    // Six rounds of 4 x 50 steps; the buffer holds 200 after the first, so every round updates:
    // 50 steps x 2 updates per step, per behaviour.
    for q in &p {
        assert_eq!((q.env_steps, q.updates), (300, 6 * 100), "{q:?}");
        assert!(q.critic_loss.is_some_and(f64::is_finite));
    }
    // Same data, different rewards: the behaviours learn different networks.
    let l = straight.learners();
    assert_ne!(td3_bits(l[0].td3()), td3_bits(l[1].td3()));
    assert_eq!(
        l[0].curve()
            .losses
            .iter()
            .map(|r| r.env_step)
            .collect::<Vec<_>>(),
        vec![100, 200, 300]
    );

    let dir = tempfile::tempdir()?;
    let ck = dir.path().join("shared");
    let mut first = SharedTrainer::new(&spec)?;
    first.set_threads(2);
    first.train_steps(600)?;
    assert_eq!(first.env_steps(), 600);
    first.checkpoint(&ck)?;
    assert!(SharedTrainer::checkpoint_exists(&ck));
    drop(first);
    let mut resumed = SharedTrainer::resume(&spec, &ck)?;
    resumed.set_threads(3);
    resumed.train_steps(u64::MAX)?;
    assert_eq!(snapshot(&resumed), snapshot(&straight));

    // A spec that trains differently is refused with the field named.
    let independent = LibrarySpec {
        training: Training::Independent,
        ..spec.clone()
    };
    let err = SharedTrainer::resume(&independent, &ck).expect_err("independent spec");
    assert!(err.to_string().contains("training"), "{err}");
    let more = LibrarySpec {
        training: Training::Shared {
            updates_per_step: 3,
        },
        ..spec.clone()
    };
    let err = SharedTrainer::resume(&more, &ck).expect_err("other updates_per_step");
    assert!(err.to_string().contains("training"), "{err}");
    Ok(())
}

#[test]
fn eight_directions_train_into_a_library_of_eight() -> Result<()> {
    let spec = tiny_shared_spec(8);
    let behaviours = spec.behaviours();
    assert_eq!(
        behaviours
            .iter()
            .map(|b| b.name.as_str())
            .collect::<Vec<_>>(),
        ["+x", "-x", "+y", "-y", "+x+y", "+x-y", "-x+y", "-x-y"]
    );
    for b in &behaviours {
        assert!((b.v[0].hypot(b.v[1]) - spec.speed).abs() < 1e-12, "{b:?}");
        assert!(b.v[2..].iter().all(|&x| x == 0.0));
    }
    let d = spec.speed / 2f64.sqrt();
    assert!((behaviours[5].v[0] - d).abs() < 1e-15 && (behaviours[5].v[1] + d).abs() < 1e-15);
    let bad = LibrarySpec {
        directions: 6,
        ..spec.clone()
    };
    assert!(
        bad.validate()
            .expect_err("6")
            .to_string()
            .contains("directions")
    );

    let spec = LibrarySpec {
        td3: Td3Config {
            total_steps: 100,
            start_steps: 800,
            update_after: 400,
            ..spec.td3.clone()
        },
        ..spec
    };
    let mut t = SharedTrainer::new(&spec)?;
    t.set_threads(2);
    t.train_steps(u64::MAX)?;
    assert_eq!(t.env_steps(), 800);
    let lib = BehaviourLibrary::from_trained(&spec, t.finish()?)?;
    assert_eq!(lib.len(), 8);
    let evals = evaluate(&lib, 1, 20, 0)?;
    assert_eq!(evals.len(), 8);
    assert_eq!(evals[7].name, "-x-y");
    Ok(())
}
