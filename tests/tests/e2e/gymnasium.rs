//! Gymnasium's semantics over the environment service: an environment created with
//! `FALL_HANDLING_TERMINATE`, `HEALTH_RULE_GYMNASIUM` and `REWARD_KIND_ANT_V5` gives, step for
//! step, Gymnasium Ant-v5's observations, rewards (with their terms) and terminations, replayed
//! from the fixture `server/sim/tests/fixtures/make_ant_fixture.py` recorded; its description
//! carries dt and the spaces; a seeded reset repeats.

use anyhow::Context as _;
use hrl_client::proto;
use hrl_tests::{TestServer, repo_root};
use proto::environment_service_client::EnvironmentServiceClient;
use serde_json::Value;

/// The fixture's recording, the parts this test replays.
struct Fixture {
    qpos0: Vec<f64>,
    qvel0: Vec<f64>,
    actions: Vec<Vec<f64>>,
    obs: Vec<Vec<f64>>,
    reward: Vec<f64>,
    reward_forward: Vec<f64>,
    terminated: Vec<bool>,
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .map(|a| a.iter().filter_map(Value::as_f64).collect())
        .unwrap_or_default()
}

fn rows(v: &Value) -> Vec<Vec<f64>> {
    v.as_array()
        .map(|a| a.iter().map(floats).collect())
        .unwrap_or_default()
}

fn load() -> anyhow::Result<Fixture> {
    let path = repo_root().join("server/sim/tests/fixtures/ant_v5_fixture.json");
    let v: Value = serde_json::from_str(&std::fs::read_to_string(path)?)?;
    Ok(Fixture {
        qpos0: floats(&v["qpos0"]),
        qvel0: floats(&v["qvel0"]),
        actions: rows(&v["actions"]),
        obs: rows(&v["obs"]),
        reward: floats(&v["reward"]),
        reward_forward: floats(&v["reward_forward"]),
        terminated: v["terminated"]
            .as_array()
            .map(|a| a.iter().map(|b| b.as_bool().unwrap_or(false)).collect())
            .unwrap_or_default(),
    })
}

fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn gymnasium_ant_v5_over_the_service() -> anyhow::Result<()> {
    let fx = load()?;
    assert_eq!(fx.actions.len(), 1000);
    assert_eq!(fx.reward.len(), 1000);
    let server = TestServer::start()?;
    let mut stub = EnvironmentServiceClient::connect(server.url()).await?;
    let env = stub
        .create_environment(proto::CreateEnvironmentRequest {
            arena: Some(hrl_client::builtin_arena("free")),
            gear: 150,
            seed: 0,
            contact_forces: true,
            fall_handling: proto::FallHandling::Terminate as i32,
            health_rule: proto::HealthRule::Gymnasium as i32,
            reward: proto::RewardKind::AntV5 as i32,
            ..Default::default()
        })
        .await?
        .into_inner();
    assert_eq!(env.dt, 0.05);
    assert_eq!(env.reward, proto::RewardKind::AntV5 as i32);
    assert_eq!(env.fall_handling, proto::FallHandling::Terminate as i32);
    let obs_space = env.observation_space.clone().unwrap_or_default();
    assert_eq!(
        (obs_space.shape, obs_space.dtype.as_str()),
        (vec![105], "float64")
    );
    let act_space = env.action_space.clone().unwrap_or_default();
    assert_eq!(
        (act_space.shape, act_space.dtype.as_str()),
        (vec![8], "float32")
    );
    assert_eq!(act_space.low, vec![-1.0; 8]);
    assert_eq!(act_space.high, vec![1.0; 8]);

    stub.reset_environment(proto::ResetEnvironmentRequest {
        id: env.id.clone(),
        qpos: fx.qpos0.clone(),
        qvel: fx.qvel0.clone(),
        seed: None,
    })
    .await?;
    let actions: Vec<proto::Action> = fx
        .actions
        .iter()
        .map(|a| proto::Action { values: a.clone() })
        .collect();
    let out = stub
        .step_environment(proto::StepEnvironmentRequest {
            id: env.id.clone(),
            actions,
            include_raw: false,
            last_only: false,
            render: None,
        })
        .await?
        .into_inner();
    assert_eq!(out.transitions.len(), fx.actions.len());
    // The fixture records every step's reward and termination, and the first observations.
    anyhow::ensure!(
        fx.reward.len() == fx.actions.len()
            && fx.reward_forward.len() == fx.actions.len()
            && fx.terminated.len() == fx.actions.len()
            && !fx.obs.is_empty(),
        "fixture incomplete: {} actions, {} rewards, {} forward rewards, {} terminated, {} observations",
        fx.actions.len(),
        fx.reward.len(),
        fx.reward_forward.len(),
        fx.terminated.len(),
        fx.obs.len()
    );
    let (mut worst_reward, mut worst_obs, mut obs_compared) = (0.0_f64, 0.0_f64, 0);
    for (t, tr) in out.transitions.iter().enumerate() {
        worst_reward = worst_reward
            .max((tr.reward - fx.reward[t]).abs())
            .max((tr.reward_terms["reward_forward"] - fx.reward_forward[t]).abs());
        assert_eq!(tr.terminated, fx.terminated[t], "step {t}");
        // Terminate: a fall is reported, never recovered.
        assert_eq!(tr.fell, fx.terminated[t], "step {t}");
        if let Some(want) = fx.obs.get(t) {
            let low = &tr
                .observation
                .as_ref()
                .with_context(|| format!("step {t} has no observation"))?
                .low;
            anyhow::ensure!(
                low.len() == want.len(),
                "step {t}: s^l has {} values, Ant-v5's observation {}",
                low.len(),
                want.len()
            );
            worst_obs = worst_obs.max(max_abs_diff(low, want));
            obs_compared += 1;
        }
    }
    eprintln!(
        "worst differences: reward over {} steps {worst_reward:e}, observation over the first \
         {obs_compared} {worst_obs:e}",
        out.transitions.len()
    );
    assert!(
        worst_reward <= 1e-9,
        "worst reward difference {worst_reward:e}"
    );
    assert!(
        worst_obs <= 1e-9,
        "worst observation difference {worst_obs:e}"
    );
    assert!(
        fx.terminated.iter().any(|t| *t),
        "nothing terminated: nothing tested"
    );

    // A seeded reset repeats; another seed differs.
    let reset = |seed: u64| {
        let mut stub = stub.clone();
        let id = env.id.clone();
        async move {
            let s = stub
                .reset_environment(proto::ResetEnvironmentRequest {
                    id,
                    qpos: vec![],
                    qvel: vec![],
                    seed: Some(seed),
                })
                .await?
                .into_inner();
            anyhow::Ok(s.observation.unwrap_or_default().low)
        }
    };
    let (a, b, c) = (reset(7).await?, reset(7).await?, reset(8).await?);
    assert_eq!(a, b, "the same seed gives the same reset");
    assert_ne!(a, c, "another seed gives another reset");
    server.assert_serving()
}

/// StepStream: one transition per action, in order; an unknown id or a second id on one stream
/// ends it with a status that says so.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn step_stream_steps_in_order_and_refuses_what_it_cannot_do() -> anyhow::Result<()> {
    let server = TestServer::start()?;
    let mut stub = EnvironmentServiceClient::connect(server.url()).await?;
    let create = || proto::CreateEnvironmentRequest {
        arena: Some(hrl_client::builtin_arena("free")),
        gear: 150,
        ..Default::default()
    };
    let id = stub.create_environment(create()).await?.into_inner().id;
    let other = stub.create_environment(create()).await?.into_inner().id;
    let step = |id: &str| proto::StepStreamRequest {
        id: id.to_owned(),
        action: Some(proto::Action {
            values: vec![0.1; 8],
        }),
        include_raw: false,
        render: None,
    };
    // Frames on the steps whose count is even.
    let framed = |id: &str| proto::StepStreamRequest {
        render: Some(proto::RenderOptions {
            camera: "top".into(),
            width: 32,
            height: 24,
            every: 2,
            format: proto::FrameFormat::Rgb8 as i32,
        }),
        ..step(id)
    };
    let requests = vec![framed(&id), framed(""), step(&id)];
    let mut out = stub
        .step_stream(tokio_stream::iter(requests))
        .await?
        .into_inner();
    let mut steps = Vec::new();
    let mut frames = Vec::new();
    while let Some(r) = out.message().await? {
        assert!(r.transition.is_some(), "{r:?}");
        steps.push(r.episode_steps);
        frames.push(r.frame.map(|f| (f.episode_steps, f.data.len())));
    }
    assert_eq!(steps.len(), 3);
    assert!(steps.windows(2).all(|w| w[1] == w[0] + 1), "{steps:?}");
    let want: Vec<_> = steps
        .iter()
        .enumerate()
        .map(|(i, &s)| (i < 2 && s % 2 == 0).then_some((s, 32 * 24 * 3)))
        .collect();
    assert_eq!(frames, want, "{steps:?}");

    let mut out = stub
        .step_stream(tokio_stream::iter(vec![step("env-nope")]))
        .await?
        .into_inner();
    let err = out.message().await.err();
    assert_eq!(err.map(|s| s.code()), Some(tonic::Code::NotFound));

    let mut out = stub
        .step_stream(tokio_stream::iter(vec![step(&id), step(&other)]))
        .await?
        .into_inner();
    assert!(out.message().await?.is_some());
    let err = out.message().await.err();
    assert!(
        err.as_ref()
            .is_some_and(|s| s.code() == tonic::Code::InvalidArgument
                && s.message().contains("open another stream")),
        "{err:?}"
    );
    server.assert_serving()
}

/// StepPool: work sent to two environments comes back once each, tagged with its id (steps
/// with a transition, resets with a state); one environment's work is done in the order sent;
/// bad work ends the call with a status that names it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn step_pool_answers_each_piece_of_work_and_refuses_bad_work() -> anyhow::Result<()> {
    let server = TestServer::start()?;
    let mut stub = EnvironmentServiceClient::connect(server.url()).await?;
    let create = || proto::CreateEnvironmentRequest {
        arena: Some(hrl_client::builtin_arena("free")),
        gear: 150,
        ..Default::default()
    };
    let a = stub.create_environment(create()).await?.into_inner().id;
    let b = stub.create_environment(create()).await?.into_inner().id;
    let step = |id: &str| proto::PoolWork {
        id: id.to_owned(),
        kind: Some(proto::pool_work::Kind::Action(proto::Action {
            values: vec![0.1; 8],
        })),
    };
    let reset = |id: &str| proto::PoolWork {
        id: id.to_owned(),
        kind: Some(proto::pool_work::Kind::Reset(
            proto::ResetEnvironmentRequest::default(),
        )),
    };
    let send = |work: Vec<proto::PoolWork>| proto::StepPoolRequest { work };
    let requests = vec![
        send(vec![reset(&a), reset(&b)]),
        send(vec![step(&a), step(&b)]),
        send(vec![step(&a)]),
    ];
    let mut out = stub
        .step_pool(tokio_stream::iter(requests))
        .await?
        .into_inner();
    let mut seen: Vec<(String, &str)> = Vec::new();
    while let Some(r) = out.message().await? {
        for d in r.done {
            let what = match (&d.transition, &d.state) {
                (Some(_), None) => "step",
                (None, Some(_)) => "reset",
                other => anyhow::bail!("a step or a reset, not {other:?}"),
            };
            seen.push((d.id, what));
        }
    }
    let of = |id: &str| -> Vec<&str> {
        seen.iter()
            .filter(|(i, _)| i == id)
            .map(|(_, w)| *w)
            .collect()
    };
    assert_eq!(of(&a), ["reset", "step", "step"], "{seen:?}");
    assert_eq!(of(&b), ["reset", "step"], "{seen:?}");

    for (work, code, needle) in [
        (vec![step("env-nope")], tonic::Code::NotFound, "env-nope"),
        (vec![], tonic::Code::InvalidArgument, "work"),
        (
            vec![step(&a), reset(&a)],
            tonic::Code::InvalidArgument,
            "listed twice",
        ),
        (
            vec![proto::PoolWork {
                id: a.clone(),
                kind: None,
            }],
            tonic::Code::InvalidArgument,
            "work[0].kind",
        ),
        (
            vec![proto::PoolWork {
                id: a.clone(),
                kind: Some(proto::pool_work::Kind::Action(proto::Action {
                    values: vec![0.1; 7],
                })),
            }],
            tonic::Code::InvalidArgument,
            "work[0].",
        ),
    ] {
        let mut out = stub
            .step_pool(tokio_stream::iter(vec![send(work)]))
            .await?
            .into_inner();
        let err = out.message().await.err();
        assert!(
            err.as_ref()
                .is_some_and(|s| s.code() == code && s.message().contains(needle)),
            "{needle}: {err:?}"
        );
    }
    server.assert_serving()
}

/// StepEnvironments: one transition per environment in the request's order; an environment
/// listed twice or an unknown one is refused.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn step_environments_steps_each_once_in_order() -> anyhow::Result<()> {
    let server = TestServer::start()?;
    let mut stub = EnvironmentServiceClient::connect(server.url()).await?;
    let mut ids = Vec::new();
    for seed in 0..2 {
        let env = proto::CreateEnvironmentRequest {
            arena: Some(hrl_client::builtin_arena("free")),
            gear: 150,
            seed,
            ..Default::default()
        };
        ids.push(stub.create_environment(env).await?.into_inner().id);
    }
    let step = |id: &str, v: f64| proto::EnvironmentAction {
        id: id.to_owned(),
        action: Some(proto::Action { values: vec![v; 8] }),
    };
    let request = |steps| proto::StepEnvironmentsRequest {
        steps,
        include_raw: true,
    };
    let out = stub
        .step_environments(request(vec![step(&ids[1], 0.5), step(&ids[0], -0.5)]))
        .await?
        .into_inner();
    assert_eq!(out.transitions.len(), 2);
    // Each environment moved once, and the answers are in the request's order.
    for (t, id) in out.transitions.iter().zip([&ids[1], &ids[0]]) {
        let state = stub
            .get_environment_state(proto::GetEnvironmentStateRequest { id: id.clone() })
            .await?
            .into_inner();
        assert_eq!(state.episode_steps, 1);
        let raw = t.raw.as_ref().context("no raw state despite include_raw")?;
        let now = state
            .raw
            .context("the environment's state has no raw state")?;
        assert_eq!(raw.qpos.len(), 15);
        assert_eq!(raw.qpos, now.qpos);
    }
    let twice = stub
        .step_environments(request(vec![step(&ids[0], 0.1), step(&ids[0], 0.1)]))
        .await
        .err();
    assert!(
        twice
            .as_ref()
            .is_some_and(|s| s.code() == tonic::Code::InvalidArgument
                && s.message().contains("listed twice")),
        "{twice:?}"
    );
    let unknown = stub
        .step_environments(request(vec![step(&ids[0], 0.1), step("env-nope", 0.1)]))
        .await
        .err();
    assert_eq!(unknown.map(|s| s.code()), Some(tonic::Code::NotFound));
    let state = stub
        .get_environment_state(proto::GetEnvironmentStateRequest { id: ids[0].clone() })
        .await?
        .into_inner();
    assert_eq!(state.episode_steps, 1, "a refused call stepped nothing");
    server.assert_serving()
}
