//! The job manager's tests: training, cancel, resume and crash counting on tiny specs.

use super::*;
use hrl_agent::{BehaviourLibrary, SharedTrainer};

use crate::operation::library_id_for;
use crate::store::{DATABASE_FILE, LocalDirStorage};

/// A spec that trains in well under a second per behaviour.
fn tiny_spec(total_steps: u64, checkpoint_every: u64) -> LibrarySpec {
    let mut spec = LibrarySpec {
        name: "tiny".into(),
        checkpoint_every,
        dynamics_samples: 50,
        curve_every: 50,
        ..LibrarySpec::default()
    };
    spec.behaviours = spec.behaviours()[..2].to_vec();
    spec.td3.hidden_sizes = vec![16, 16];
    spec.td3.total_steps = total_steps;
    spec.td3.start_steps = 50;
    spec.td3.update_after = 50;
    spec.td3.update_every = 25;
    spec.td3.batch_size = 16;
    spec.td3.replay_size = 1000;
    spec
}

struct Fixture {
    dir: tempfile::TempDir,
    store: Arc<Store>,
    storage: Arc<LocalDirStorage>,
}

fn fixture() -> Fixture {
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let store =
        Arc::new(Store::open(&dir.path().join(DATABASE_FILE)).unwrap_or_else(|e| panic!("{e}")));
    let storage = Arc::new(LocalDirStorage::new(dir.path()).unwrap_or_else(|e| panic!("{e}")));
    Fixture {
        dir,
        store,
        storage,
    }
}

fn manager(f: &Fixture, cfg: &JobsConfig) -> JobManager {
    JobManager::start(
        cfg,
        Arc::clone(&f.store),
        Arc::clone(&f.storage) as Arc<dyn ArtefactStorage>,
        f.dir.path(),
        None,
    )
    .unwrap_or_else(|e| panic!("{e}"))
}

fn cfg(workers: usize) -> JobsConfig {
    JobsConfig {
        workers,
        chunk_steps: 25,
        progress_persist_secs: 0,
        ..JobsConfig::default()
    }
}

fn wait_done(m: &JobManager, id: &str) -> OperationRecord {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let r = m.get(id).unwrap_or_else(|e| panic!("{e}"));
        if r.state.is_done() {
            return r;
        }
        assert!(Instant::now() < deadline, "operation never finished: {r:?}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// An unfinished TrainLibrary operation as a dying server leaves it in the store.
fn interrupted_operation(f: &Fixture, spec: &LibrarySpec) -> String {
    let spec_json = serde_json::to_string(spec).unwrap_or_else(|e| panic!("{e}"));
    let mut record = OperationRecord::new(
        new_operation_id(),
        OperationKind::TrainLibrary,
        spec_json,
        initial_progress(spec),
    );
    record.state = OpState::Running;
    f.store
        .put_operation(&record)
        .unwrap_or_else(|e| panic!("{e}"));
    record.id
}

#[test]
fn an_operation_the_server_died_under_is_failed_at_max_crashes() {
    let f = fixture();
    // A clean stop leaves its marker: the next start does not count a crash.
    manager(&f, &cfg(1)).shutdown();
    let id = interrupted_operation(&f, &tiny_spec(150, 50));
    let crashy = JobsConfig {
        max_crashes: 1,
        ..cfg(1)
    };
    let m = manager(&f, &crashy);
    let r = wait_done(&m, &id);
    assert_eq!(
        r.state,
        OpState::Succeeded,
        "resumed after a clean stop: {r:?}"
    );
    assert_eq!((r.resume_count, r.crash_count), (1, 0));
    // No marker (this manager is never shut down): the start after it counts a crash and,
    // at jobs.max_crashes, fails the operation instead of resuming it.
    let id = interrupted_operation(&f, &tiny_spec(150, 50));
    let m2 = manager(&f, &crashy);
    let r = m2.get(&id).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(r.state, OpState::Failed, "{r:?}");
    assert_eq!(r.crash_count, 1);
    let (code, message) = r.error.unwrap_or_default();
    assert_eq!(code, tonic::Code::Internal as i32);
    assert!(
        message.contains("died 1 times") && message.contains("jobs.max_crashes"),
        "{message}"
    );
    m2.shutdown();
    m.shutdown();
}

/// A cancel stops a training between two TD3 updates. Here a round of updates (300 of
/// minibatch 512 through 256-wide networks) takes seconds and nearly all the time is
/// spent in rounds; a cancel used to wait for the round to end.
#[test]
fn a_cancel_stops_a_round_between_two_updates() {
    let f = fixture();
    let m = manager(&f, &cfg(1));
    let mut spec = tiny_spec(100_000, 50_000);
    spec.behaviours.truncate(1);
    spec.td3.hidden_sizes = vec![256, 256];
    spec.td3.batch_size = 512;
    spec.td3.start_steps = 300;
    spec.td3.update_after = 300;
    spec.td3.update_every = 300;
    let a = m
        .submit_training(spec, "{}".into())
        .unwrap_or_else(|e| panic!("{e}"));
    // Past the first round, then well into the second.
    let deadline = Instant::now() + Duration::from_secs(120);
    while m.get(&a.id).map(|r| r.progress.env_steps()).unwrap_or(0) <= 300 {
        assert!(Instant::now() < deadline, "the first round never ended");
        std::thread::sleep(Duration::from_millis(5));
    }
    std::thread::sleep(Duration::from_millis(300));
    let asked = Instant::now();
    m.cancel(&a.id).unwrap_or_else(|e| panic!("{e}"));
    let done = wait_done(&m, &a.id);
    let took = asked.elapsed();
    assert_eq!(done.state, OpState::Cancelled, "{done:?}");
    assert!(
        took < Duration::from_secs(1),
        "the cancel took {took:?} to take effect"
    );
    m.shutdown();
}

/// A cancel is in the store before its answer, and a server that restarts before the
/// workers stopped ends the operation CANCELLED instead of resuming it (it used to resume).
#[test]
fn a_cancel_is_recorded_at_once_and_survives_a_restart() {
    let f = fixture();
    let m = manager(&f, &cfg(1));
    let a = m
        .submit_training(tiny_spec(100_000, 50_000), "{}".into())
        .unwrap_or_else(|e| panic!("{e}"));
    let deadline = Instant::now() + Duration::from_secs(30);
    while m.get(&a.id).map(|r| r.progress.env_steps()).unwrap_or(0) == 0 {
        assert!(Instant::now() < deadline, "never started");
        std::thread::sleep(Duration::from_millis(5));
    }
    m.cancel(&a.id).unwrap_or_else(|e| panic!("{e}"));
    let stored = f
        .store
        .get_operation(&a.id)
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(
        stored.is_some_and(|r| r.cancel_requested),
        "not recorded at once"
    );
    m.shutdown();

    // The record as a server killed between the cancel and the workers' stop leaves it.
    let id = interrupted_operation(&f, &tiny_spec(150, 50));
    let mut record = f
        .store
        .get_operation(&id)
        .unwrap_or_else(|e| panic!("{e}"))
        .unwrap_or_else(|| panic!("no record"));
    record.cancel_requested = true;
    f.store
        .put_operation(&record)
        .unwrap_or_else(|e| panic!("{e}"));
    let m = manager(&f, &cfg(1));
    let r = m.get(&id).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(r.state, OpState::Cancelled, "resumed after a cancel: {r:?}");
    assert_eq!(r.resume_count, 0);
    m.shutdown();
}

#[test]
fn queued_running_succeeded_with_library_and_no_checkpoints_left() {
    let f = fixture();
    let m = manager(&f, &cfg(2));
    let spec = tiny_spec(150, 50);
    let r = m
        .submit_training(spec, "{}".into())
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(r.state, OpState::Queued);
    assert_eq!(r.progress.total_steps(), 300);
    let rx = match m.watch(&r.id) {
        Ok(Watch::Live(rx)) => rx,
        other => panic!("{other:?}"),
    };
    // The live channel sees the states in order (polled: this is a plain thread).
    let mut seen = vec![OpState::Queued];
    let deadline = Instant::now() + Duration::from_secs(60);
    while !seen.last().is_some_and(|s| s.is_done()) && Instant::now() < deadline {
        let s = rx.borrow().state;
        if seen.last() != Some(&s) {
            seen.push(s);
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    assert_eq!(seen.first(), Some(&OpState::Queued));
    assert_eq!(seen.last(), Some(&OpState::Succeeded), "{seen:?}");
    let done = wait_done(&m, &r.id);
    assert_eq!(done.state, OpState::Succeeded, "{done:?}");
    assert_eq!(done.progress.env_steps(), 300);
    let lib = done.result.clone().unwrap_or_default();
    assert_eq!(lib, library_id_for(&r.id));
    let art = f.store.get_artefact(&lib).unwrap_or_else(|e| panic!("{e}"));
    let art = art.unwrap_or_else(|| panic!("no artefact for {lib}"));
    assert!(
        art.digest.size > 0 && art.digest.files.len() == 3,
        "{art:?}"
    );
    if let Err(e) = BehaviourLibrary::load(&f.dir.path().join(&art.path)) {
        panic!("the saved library does not load: {e}");
    }
    // The job is retired (checkpoints deleted) right after its final snapshot.
    let ckpts = f.dir.path().join(JOBS_DIR).join(&r.id);
    let deadline = Instant::now() + Duration::from_secs(10);
    while ckpts.exists() {
        assert!(Instant::now() < deadline, "checkpoints never deleted");
        std::thread::sleep(Duration::from_millis(5));
    }
    // Finished operations come from the store.
    assert!(matches!(m.watch(&r.id), Ok(Watch::Finished(_))));
    assert!(matches!(
        m.cancel(&r.id),
        Err(ServerError::FailedPrecondition { .. })
    ));
    m.shutdown();
}

#[test]
fn cancel_queued_and_running() {
    let f = fixture();
    let m = manager(&f, &cfg(1));
    // The first job occupies the only worker; the second stays queued.
    let a = m
        .submit_training(tiny_spec(100_000, 50_000), "{}".into())
        .unwrap_or_else(|e| panic!("{e}"));
    let b = m
        .submit_training(tiny_spec(100, 50), "{}".into())
        .unwrap_or_else(|e| panic!("{e}"));
    let deadline = Instant::now() + Duration::from_secs(30);
    while m.get(&a.id).map(|r| r.progress.env_steps()).unwrap_or(0) == 0 {
        assert!(Instant::now() < deadline, "job a never started");
        std::thread::sleep(Duration::from_millis(10));
    }
    let cb = m.cancel(&b.id).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(cb.state, OpState::Cancelled, "queued → cancelled at once");
    assert_eq!(
        cb.error.as_ref().map(|e| e.0),
        Some(tonic::Code::Cancelled as i32)
    );
    let started = Instant::now();
    let ca = m.cancel(&a.id).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(ca.state, OpState::Running, "running: stops after its chunk");
    let done = wait_done(&m, &a.id);
    assert_eq!(done.state, OpState::Cancelled);
    assert!(started.elapsed() < Duration::from_secs(10));
    assert!(done.result.is_none());
    let artefacts = f
        .store
        .list_artefacts(None)
        .unwrap_or_else(|e| panic!("listing artefacts: {e}"));
    assert!(artefacts.is_empty(), "artefacts left: {artefacts:?}");
    // Cancelling again is a no-op; unknown ids are NOT_FOUND.
    assert_eq!(
        m.cancel(&a.id).map(|r| r.state).ok(),
        Some(OpState::Cancelled)
    );
    assert!(matches!(
        m.get("op-nope"),
        Err(ServerError::OperationNotFound { .. })
    ));
    m.shutdown();
}

/// Submits `spec`, waits until it has trained `steps` environment steps, shuts the
/// manager down and returns the operation id.
fn train_then_shut_down(f: &Fixture, spec: &LibrarySpec, steps: u64) -> String {
    let m = manager(f, &cfg(2));
    let r = m
        .submit_training(
            spec.clone(),
            serde_json::to_string(spec).unwrap_or_default(),
        )
        .unwrap_or_else(|e| panic!("{e}"));
    let deadline = Instant::now() + Duration::from_secs(30);
    while m.get(&r.id).map(|r| r.progress.env_steps()).unwrap_or(0) < steps {
        assert!(Instant::now() < deadline, "never trained {steps} steps");
        std::thread::sleep(Duration::from_millis(5));
    }
    m.shutdown();
    r.id
}

#[test]
fn shutdown_checkpoints_and_restart_resumes_exactly() {
    let f = fixture();
    let spec = tiny_spec(600, 100);
    let id = train_then_shut_down(&f, &spec, 100);
    let stored = f.store.get_operation(&id).unwrap_or_default();
    let stored = stored.unwrap_or_else(|| panic!("no record"));
    assert!(!stored.state.is_done(), "{stored:?}");
    let at_stop = stored.progress.env_steps();
    assert!(at_stop < 1200, "it was stopped before the end: {stored:?}");

    let m = manager(&f, &cfg(2));
    let done = wait_done(&m, &id);
    assert_eq!(done.state, OpState::Succeeded, "{done:?}");
    assert_eq!(done.resume_count, 1);
    assert!(
        done.notes.iter().any(|n| n.contains("resumed from step")),
        "{:?}",
        done.notes
    );
    assert_eq!(done.progress.env_steps(), 1200, "exact, not double-counted");
    let lib = f
        .store
        .get_artefact(done.result.as_deref().unwrap_or_default())
        .unwrap_or_default()
        .unwrap_or_else(|| panic!("no library"));
    let lib =
        BehaviourLibrary::load(&f.dir.path().join(&lib.path)).unwrap_or_else(|e| panic!("{e}"));
    for b in &lib.manifest().behaviours {
        assert_eq!(b.env_steps, 600);
    }
    m.shutdown();
}

#[test]
fn a_shared_buffer_library_is_one_unit_and_resumes_bit_exactly() {
    let f = fixture();
    let spec = LibrarySpec {
        training: Training::Shared {
            updates_per_step: 2,
        },
        ..tiny_spec(300, 200)
    };
    let id = train_then_shut_down(&f, &spec, 200);
    let stored = f.store.get_operation(&id).unwrap_or_default();
    let stored = stored.unwrap_or_else(|| panic!("no record"));
    assert!(!stored.state.is_done(), "{stored:?}");
    // Both behaviours advance together: one unit trains them round by round.
    let steps: Vec<u64> = stored
        .progress
        .behaviours
        .iter()
        .map(|b| b.env_steps)
        .collect();
    assert_eq!(steps[0], steps[1], "{stored:?}");

    let m = manager(&f, &cfg(2));
    let done = wait_done(&m, &id);
    assert_eq!(done.state, OpState::Succeeded, "{done:?}");
    assert_eq!(done.progress.env_steps(), 600, "exact, not double-counted");
    let lib = f
        .store
        .get_artefact(done.result.as_deref().unwrap_or_default())
        .unwrap_or_default()
        .unwrap_or_else(|| panic!("no library"));
    let lib =
        BehaviourLibrary::load(&f.dir.path().join(&lib.path)).unwrap_or_else(|e| panic!("{e}"));
    // The stopped and resumed training equals one straight run.
    let mut straight = SharedTrainer::new(&spec).unwrap_or_else(|e| panic!("{e}"));
    straight
        .train_steps(u64::MAX)
        .unwrap_or_else(|e| panic!("{e}"));
    let straight =
        BehaviourLibrary::from_trained(&spec, straight.finish().unwrap_or_else(|e| panic!("{e}")))
            .unwrap_or_else(|e| panic!("{e}"));
    for b in 0..2 {
        assert_eq!(
            lib.actor(b).unwrap_or_default(),
            straight.actor(b).unwrap_or_default(),
            "behaviour {b}"
        );
    }
    m.shutdown();
}
