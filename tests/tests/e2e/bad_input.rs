//! Malformed requests, sent with the raw generated stub (no client-side checks), each get the
//! right gRPC code and a message naming the field — and never hurt the server.
//!
//! Every case runs twice: alone on a fresh server (one test each, so a failure
//! names the case), and all in a row on one server that must still report SERVING and step a
//! healthy environment afterwards.

use hrl_proto::v1 as pb;
use hrl_proto::v1::environment_service_client::EnvironmentServiceClient;
use hrl_tests::TestServer;
use tonic::Code;
use tonic::transport::Channel;

type Stub = EnvironmentServiceClient<Channel>;

/// Asserts `result` is an error with `code` whose message contains every string in `needles`.
fn expect_status<T: std::fmt::Debug>(
    result: Result<tonic::Response<T>, tonic::Status>,
    code: Code,
    needles: &[&str],
) -> anyhow::Result<()> {
    let status = match result {
        Ok(resp) => anyhow::bail!("expected {code:?} naming {needles:?}, got OK: {resp:?}"),
        Err(s) => s,
    };
    anyhow::ensure!(
        status.code() == code,
        "expected {code:?}, got {:?}: {}",
        status.code(),
        status.message()
    );
    for n in needles {
        anyhow::ensure!(
            status.message().contains(n),
            "{code:?} message does not name {n:?}: {}",
            status.message()
        );
    }
    Ok(())
}

fn builtin(name: &str) -> Option<pb::ArenaSpec> {
    Some(pb::ArenaSpec {
        kind: Some(pb::arena_spec::Kind::Builtin(name.to_owned())),
    })
}

fn maze(rows: &[&str]) -> pb::CreateEnvironmentRequest {
    maze_rows(rows.iter().map(|s| (*s).to_owned()).collect())
}

fn maze_rows(rows: Vec<String>) -> pb::CreateEnvironmentRequest {
    pb::CreateEnvironmentRequest {
        arena: Some(pb::ArenaSpec {
            kind: Some(pb::arena_spec::Kind::Maze(pb::MazeMap {
                rows,
                scale: 0.0,
                wall_height: 0.0,
            })),
        }),
        gear: 150,
        seed: 0,
        contact_forces: false,
        ..Default::default()
    }
}

fn step(id: &str, actions: Vec<Vec<f64>>) -> pb::StepEnvironmentRequest {
    pb::StepEnvironmentRequest {
        id: id.to_owned(),
        actions: actions
            .into_iter()
            .map(|values| pb::Action { values })
            .collect(),
        include_raw: false,
        last_only: true,
        render: None,
    }
}

/// Eight valid values with `bad` at index 3.
fn action_with(bad: f64) -> Vec<f64> {
    let mut a = vec![0.1; 8];
    a[3] = bad;
    a
}

/// `limits.max_actions_per_step` from the shipped default config.
fn default_batch_limit() -> anyhow::Result<usize> {
    let path = hrl_tests::repo_root().join("configs/server.json");
    let cfg: serde_json::Value = serde_json::from_slice(&std::fs::read(&path)?)?;
    cfg["limits"]["max_actions_per_step"]
        .as_u64()
        .map(|n| n as usize)
        .ok_or_else(|| anyhow::anyhow!("no limits.max_actions_per_step in {}", path.display()))
}

async fn map_ragged_rows(s: &mut Stub, _env: &str) -> anyhow::Result<()> {
    let r = s
        .create_environment(maze(&["11111", "1r001", "101", "11111"]))
        .await;
    expect_status(r, Code::InvalidArgument, &["rows[2]"])
}

async fn map_without_reset(s: &mut Stub, _env: &str) -> anyhow::Result<()> {
    let r = s
        .create_environment(maze(&["1111", "1001", "1g01", "1111"]))
        .await;
    expect_status(r, Code::InvalidArgument, &["rows", "reset"])
}

async fn map_unknown_symbol(s: &mut Stub, _env: &str) -> anyhow::Result<()> {
    let r = s
        .create_environment(maze(&["1111", "1r01", "10x1", "1111"]))
        .await;
    expect_status(r, Code::InvalidArgument, &["rows[2][2]", "'x'"])
}

async fn map_too_large(s: &mut Stub, _env: &str) -> anyhow::Result<()> {
    let mut rows = vec!["0".repeat(1000); 1000];
    rows[1].replace_range(1..2, "r");
    let r = s.create_environment(maze_rows(rows)).await;
    // Above limits.max_maze_cells: a resource limit, named by its config key.
    expect_status(
        r,
        Code::ResourceExhausted,
        &["arena.maze", "max_maze_cells"],
    )
}

async fn map_too_many_rows(s: &mut Stub, _env: &str) -> anyhow::Result<()> {
    // Few cells (under the cell limit) but more rows than a map may have.
    let mut rows = vec!["0".to_owned(); 100];
    rows[1] = "r".to_owned();
    let r = s.create_environment(maze_rows(rows)).await;
    expect_status(r, Code::InvalidArgument, &["arena.maze.rows"])
}

async fn map_no_rows(s: &mut Stub, _env: &str) -> anyhow::Result<()> {
    let r = s.create_environment(maze(&[])).await;
    expect_status(r, Code::InvalidArgument, &["rows"])
}

async fn map_bad_scale(s: &mut Stub, _env: &str) -> anyhow::Result<()> {
    let mut req = maze(&["111", "1r1", "111"]);
    if let Some(pb::ArenaSpec {
        kind: Some(pb::arena_spec::Kind::Maze(m)),
    }) = req.arena.as_mut()
    {
        m.scale = f64::NAN;
    }
    let r = s.create_environment(req).await;
    expect_status(r, Code::InvalidArgument, &["scale"])
}

async fn walls_negative_size(s: &mut Stub, _env: &str) -> anyhow::Result<()> {
    let req = pb::CreateEnvironmentRequest {
        arena: Some(pb::ArenaSpec {
            kind: Some(pb::arena_spec::Kind::Walls(pb::WallList {
                walls: vec![
                    pb::WallBox {
                        center_x: 3.0,
                        center_y: 0.0,
                        half_x: 0.5,
                        half_y: 2.0,
                        height: 1.0,
                    },
                    pb::WallBox {
                        center_x: -3.0,
                        center_y: 0.0,
                        half_x: -1.0,
                        half_y: 2.0,
                        height: 1.0,
                    },
                ],
                start_x: 0.0,
                start_y: 0.0,
            })),
        }),
        gear: 150,
        seed: 0,
        contact_forces: false,
        ..Default::default()
    };
    let r = s.create_environment(req).await;
    expect_status(r, Code::InvalidArgument, &["walls[1]"])
}

async fn nan_action(s: &mut Stub, env: &str) -> anyhow::Result<()> {
    let r = s
        .step_environment(step(env, vec![vec![0.0; 8], action_with(f64::NAN)]))
        .await;
    expect_status(r, Code::InvalidArgument, &["actions[1].values[3]"])
}

async fn inf_action(s: &mut Stub, env: &str) -> anyhow::Result<()> {
    let r = s
        .step_environment(step(env, vec![action_with(f64::INFINITY)]))
        .await;
    expect_status(r, Code::InvalidArgument, &["actions[0].values[3]"])?;
    let r = s
        .step_environment(step(env, vec![action_with(f64::NEG_INFINITY)]))
        .await;
    expect_status(r, Code::InvalidArgument, &["actions[0].values[3]"])
}

async fn wrong_length_action(s: &mut Stub, env: &str) -> anyhow::Result<()> {
    let r = s
        .step_environment(step(env, vec![vec![0.0; 8], vec![0.0; 8], vec![0.0; 5]]))
        .await;
    expect_status(r, Code::InvalidArgument, &["actions[2]", "8"])?;
    let r = s.step_environment(step(env, vec![vec![0.0; 9]])).await;
    expect_status(r, Code::InvalidArgument, &["actions[0]"])
}

async fn empty_actions(s: &mut Stub, env: &str) -> anyhow::Result<()> {
    let r = s.step_environment(step(env, vec![])).await;
    expect_status(r, Code::InvalidArgument, &["actions"])
}

async fn oversized_batch(s: &mut Stub, env: &str) -> anyhow::Result<()> {
    let limit = default_batch_limit()?;
    let r = s
        .step_environment(step(env, vec![vec![0.0; 8]; limit + 1]))
        .await;
    expect_status(
        r,
        Code::ResourceExhausted,
        &["actions", "max_actions_per_step"],
    )
}

async fn step_unknown_id(s: &mut Stub, _env: &str) -> anyhow::Result<()> {
    let r = s
        .step_environment(step("no-such-env", vec![vec![0.0; 8]]))
        .await;
    expect_status(r, Code::NotFound, &["no-such-env"])
}

async fn get_unknown_id(s: &mut Stub, _env: &str) -> anyhow::Result<()> {
    let r = s
        .get_environment_state(pb::GetEnvironmentStateRequest {
            id: "no-such-env".into(),
        })
        .await;
    expect_status(r, Code::NotFound, &["no-such-env"])
}

async fn delete_unknown_id(s: &mut Stub, _env: &str) -> anyhow::Result<()> {
    let r = s
        .delete_environment(pb::DeleteEnvironmentRequest {
            id: "no-such-env".into(),
        })
        .await;
    expect_status(r, Code::NotFound, &["no-such-env"])
}

async fn reset_unknown_id(s: &mut Stub, _env: &str) -> anyhow::Result<()> {
    let r = s
        .reset_environment(pb::ResetEnvironmentRequest {
            id: "no-such-env".into(),
            qpos: vec![],
            qvel: vec![],
            ..Default::default()
        })
        .await;
    expect_status(r, Code::NotFound, &["no-such-env"])
}

async fn reset_wrong_length_qpos(s: &mut Stub, env: &str) -> anyhow::Result<()> {
    let r = s
        .reset_environment(pb::ResetEnvironmentRequest {
            id: env.to_owned(),
            qpos: vec![0.0; 14],
            qvel: vec![0.0; 14],
            ..Default::default()
        })
        .await;
    expect_status(r, Code::InvalidArgument, &["qpos", "15"])
}

async fn reset_qpos_without_qvel(s: &mut Stub, env: &str) -> anyhow::Result<()> {
    let mut qpos = vec![0.0; 15];
    qpos[2] = 0.75;
    qpos[3] = 1.0;
    let r = s
        .reset_environment(pb::ResetEnvironmentRequest {
            id: env.to_owned(),
            qpos,
            qvel: vec![],
            ..Default::default()
        })
        .await;
    expect_status(r, Code::InvalidArgument, &["qvel"])
}

async fn reset_nan_qvel(s: &mut Stub, env: &str) -> anyhow::Result<()> {
    let mut qpos = vec![0.0; 15];
    qpos[2] = 0.75;
    qpos[3] = 1.0;
    let mut qvel = vec![0.0; 14];
    qvel[6] = f64::NAN;
    let r = s
        .reset_environment(pb::ResetEnvironmentRequest {
            id: env.to_owned(),
            qpos,
            qvel,
            ..Default::default()
        })
        .await;
    expect_status(r, Code::InvalidArgument, &["qvel[6]"])
}

async fn bad_gear(s: &mut Stub, _env: &str) -> anyhow::Result<()> {
    let r = s
        .create_environment(pb::CreateEnvironmentRequest {
            arena: builtin("free"),
            gear: 77,
            seed: 0,
            contact_forces: false,
            ..Default::default()
        })
        .await;
    expect_status(r, Code::InvalidArgument, &["gear", "77"])
}

async fn unknown_builtin_arena(s: &mut Stub, _env: &str) -> anyhow::Result<()> {
    let r = s
        .create_environment(pb::CreateEnvironmentRequest {
            arena: builtin("atlantis"),
            gear: 150,
            seed: 0,
            contact_forces: false,
            ..Default::default()
        })
        .await;
    expect_status(r, Code::InvalidArgument, &["arena", "atlantis"])
}

async fn missing_arena(s: &mut Stub, _env: &str) -> anyhow::Result<()> {
    let r = s
        .create_environment(pb::CreateEnvironmentRequest {
            arena: None,
            gear: 150,
            seed: 0,
            contact_forces: false,
            ..Default::default()
        })
        .await;
    expect_status(r, Code::InvalidArgument, &["arena"])?;
    // An ArenaSpec with no kind set is missing too.
    let r = s
        .create_environment(pb::CreateEnvironmentRequest {
            arena: Some(pb::ArenaSpec { kind: None }),
            gear: 150,
            seed: 0,
            contact_forces: false,
            ..Default::default()
        })
        .await;
    expect_status(r, Code::InvalidArgument, &["arena"])
}

/// A fresh healthy environment for the cases that need one.
async fn healthy_env(s: &mut Stub) -> anyhow::Result<String> {
    Ok(s.create_environment(pb::CreateEnvironmentRequest {
        arena: builtin("free"),
        gear: 150,
        seed: 1,
        contact_forces: false,
        ..Default::default()
    })
    .await?
    .into_inner()
    .id)
}

/// After bad input the server still serves and the environment still steps.
async fn still_works(server: &TestServer, s: &mut Stub, env: &str) -> anyhow::Result<()> {
    server.assert_serving()?;
    let resp = s
        .step_environment(step(env, vec![vec![0.2; 8]; 3]))
        .await
        .map_err(|e| anyhow::anyhow!("stepping a healthy env after bad input: {e}"))?
        .into_inner();
    anyhow::ensure!(
        resp.transitions.len() == 1,
        "a last_only step returned {} transitions, not 1",
        resp.transitions.len()
    );
    Ok(())
}

macro_rules! cases {
    ($($name:ident),* $(,)?) => {
        $(
            #[tokio::test(flavor = "multi_thread", worker_threads = 1)]
            async fn $name() -> anyhow::Result<()> {
                let server = TestServer::start()?;
                let mut stub = server.raw_stub().await?;
                let env = healthy_env(&mut stub).await?;
                super::$name(&mut stub, &env).await?;
                still_works(&server, &mut stub, &env).await
            }
        )*

        #[tokio::test(flavor = "multi_thread", worker_threads = 1)]
        async fn all_cases_on_one_server_then_still_serving() -> anyhow::Result<()> {
            let server = TestServer::start()?;
            let mut stub = server.raw_stub().await?;
            let env = healthy_env(&mut stub).await?;
            $(
                super::$name(&mut stub, &env)
                    .await
                    .map_err(|e| e.context(stringify!($name)))?;
            )*
            still_works(&server, &mut stub, &env).await?;
            // Nothing half-created: only the healthy environment is live.
            let live = stub.list_environments(pb::ListEnvironmentsRequest::default()).await?.into_inner();
            anyhow::ensure!(live.environments.len() == 1, "live after bad input: {live:?}");
            Ok(())
        }
    };
}

mod each {
    use super::*;
    cases!(
        map_ragged_rows,
        map_without_reset,
        map_unknown_symbol,
        map_too_large,
        map_too_many_rows,
        map_no_rows,
        map_bad_scale,
        walls_negative_size,
        nan_action,
        inf_action,
        wrong_length_action,
        empty_actions,
        oversized_batch,
        step_unknown_id,
        get_unknown_id,
        delete_unknown_id,
        reset_unknown_id,
        reset_wrong_length_qpos,
        reset_qpos_without_qvel,
        reset_nan_qvel,
        bad_gear,
        unknown_builtin_arena,
        missing_arena,
    );
}

/// A small batch limit set through a `HRL__` environment variable: at the limit is fine, one
/// more is RESOURCE_EXHAUSTED naming the limit's config key.
#[tokio::test(flavor = "multi_thread", worker_threads = 1)]
async fn batch_limit_from_environment_variable() -> anyhow::Result<()> {
    let server = TestServer::builder()
        .env("HRL__LIMITS__MAX_ACTIONS_PER_STEP", "16")
        .start()?;
    let mut stub = server.raw_stub().await?;
    let env = healthy_env(&mut stub).await?;
    stub.step_environment(step(&env, vec![vec![0.0; 8]; 16]))
        .await?;
    let r = stub
        .step_environment(step(&env, vec![vec![0.0; 8]; 17]))
        .await;
    expect_status(r, Code::ResourceExhausted, &["max_actions_per_step", "16"])?;
    still_works(&server, &mut stub, &env).await
}

/// The environment limit set through a config file: the third create is RESOURCE_EXHAUSTED,
/// and deleting one makes room again.
#[tokio::test(flavor = "multi_thread", worker_threads = 1)]
async fn environment_limit_from_config_file() -> anyhow::Result<()> {
    let server = TestServer::builder()
        .config(serde_json::json!({ "limits": { "max_environments": 2 } }))
        .start()?;
    let mut stub = server.raw_stub().await?;
    let a = healthy_env(&mut stub).await?;
    let _b = healthy_env(&mut stub).await?;
    let r = stub
        .create_environment(pb::CreateEnvironmentRequest {
            arena: builtin("free"),
            gear: 150,
            seed: 0,
            contact_forces: false,
            ..Default::default()
        })
        .await;
    expect_status(r, Code::ResourceExhausted, &["max_environments"])?;
    stub.delete_environment(pb::DeleteEnvironmentRequest { id: a })
        .await?;
    let c = healthy_env(&mut stub).await?;
    still_works(&server, &mut stub, &c).await
}
