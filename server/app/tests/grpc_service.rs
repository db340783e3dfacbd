//! The gRPC surface against an in-process server on 127.0.0.1:0, through hrl-client.

use std::time::Duration;

use anyhow::Context as _;
use hrl_client::{Client, ClientError, ServingStatus, builtin_arena, maze_arena, proto};
use hrl_server::{ServerConfig, ServerHandle};
use tonic::Code;

async fn start(
    max_environments: usize,
) -> anyhow::Result<(ServerHandle, Client, tempfile::TempDir)> {
    let dir = tempfile::tempdir()?;
    let mut config = ServerConfig::default();
    config.server.listen = "127.0.0.1:0".into();
    config.server.data_dir = dir.path().join("data");
    config.limits.max_environments = max_environments;
    config.limits.max_actions_per_step = 50;
    let mut server = ServerHandle::spawn(config).await?;
    tokio::time::timeout(Duration::from_secs(60), server.ready()).await??;
    let client = Client::connect(&server.url()).await?;
    anyhow::ensure!(
        client.health("").await? == ServingStatus::Serving,
        "ready, but health does not say SERVING"
    );
    Ok((server, client, dir))
}

fn create(arena: proto::ArenaSpec, gear: u32, seed: u64) -> proto::CreateEnvironmentRequest {
    proto::CreateEnvironmentRequest {
        arena: Some(arena),
        gear,
        seed,
        contact_forces: false,
        ..Default::default()
    }
}

fn code_and_message<T: std::fmt::Debug>(r: Result<T, ClientError>) -> (Code, String) {
    match r {
        Err(ClientError::Rpc { code, message }) => (code, message),
        other => panic!("expected an RPC error, got {other:?}"),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn environment_lifecycle_and_errors() -> anyhow::Result<()> {
    let (server, client, dir) = start(2).await?;
    assert!(
        dir.path().join("data").is_dir(),
        "data dir {} was not created",
        dir.path().join("data").display()
    );
    assert_eq!(
        client.health(hrl_server::ENVIRONMENT_SERVICE).await?,
        ServingStatus::Serving
    );

    let env = client
        .create_environment(create(builtin_arena("cross"), 150, 3))
        .await?;
    assert!(env.id.starts_with("env-"));
    assert_eq!(env.arena, "cross");
    let layout = env.layout.clone().unwrap_or_default();
    assert_eq!(layout.action_dim, 8);
    assert_eq!(
        (layout.low.len(), layout.mid.len(), layout.high.len()),
        (27, 7, 2)
    );

    // Full batch, with raw state.
    let out = client
        .step(&env.id, vec![vec![0.1; 8]; 20], true, false)
        .await?;
    assert_eq!(out.transitions.len(), 20);
    assert_eq!(out.steps, 20);
    assert_eq!(out.episode_steps, 20);
    let raw = out.transitions[19].raw.clone().unwrap_or_default();
    assert_eq!((raw.qpos.len(), raw.qvel.len()), (15, 14));
    // last_only: one transition, counters keep counting.
    let last = client
        .step(&env.id, vec![vec![0.0; 8]; 10], false, true)
        .await?;
    assert_eq!(last.transitions.len(), 1);
    assert!(last.transitions[0].raw.is_none());
    assert_eq!(last.steps, 30);

    // State agrees with the last transition.
    let state = client.get_environment_state(&env.id).await?;
    assert_eq!(state.observation, last.transitions[0].observation);
    assert_eq!(state.steps, 30);

    // Seeded reset is reproducible across environments with the same seed.
    let other = client
        .create_environment(create(builtin_arena("cross"), 150, 3))
        .await?;
    let a = client.get_environment_state(&other.id).await?;
    let b = client.reset_environment(&env.id, vec![], vec![]).await?;
    assert_eq!(b.episode_steps, 0);
    assert_eq!(b.steps, 30);
    // env has been reset twice with seed 3 (creation + now), other once: different draws,
    // but both start at the cross start (0, 0) within the reset noise.
    let hb = b
        .observation
        .context("the reset state has no observation")?
        .high;
    let ha = a.observation.context("the state has no observation")?.high;
    assert_eq!((ha.len(), hb.len()), (2, 2), "s^h is x, y");
    assert!(
        ha.iter().chain(&hb).all(|v| v.abs() <= 0.1),
        "{ha:?} {hb:?}"
    );
    // Reset to an explicit state round-trips qpos.
    let qpos = raw.qpos.clone();
    let s = client
        .reset_environment(&other.id, qpos.clone(), vec![0.0; 14])
        .await?;
    assert_eq!(s.raw.unwrap_or_default().qpos, qpos);

    // Limits and validation.
    let (code, msg) = code_and_message(
        client
            .create_environment(create(builtin_arena("free"), 150, 0))
            .await,
    );
    assert_eq!(code, Code::ResourceExhausted, "{msg}");
    assert!(msg.contains("limits.max_environments"), "{msg}");
    let mut bad = vec![vec![0.0; 8]; 5];
    bad[3][5] = f64::NAN;
    let before = client.get_environment_state(&env.id).await?.steps;
    let (code, msg) = code_and_message(client.step(&env.id, bad, false, false).await);
    assert_eq!(code, Code::InvalidArgument);
    assert!(
        msg.contains("actions[3].values[5]") && msg.contains("NaN"),
        "{msg}"
    );
    assert_eq!(
        client.get_environment_state(&env.id).await?.steps,
        before,
        "no action of a bad batch is stepped"
    );
    let (code, msg) =
        code_and_message(client.step(&env.id, vec![vec![0.0; 7]], false, false).await);
    assert_eq!(code, Code::InvalidArgument);
    assert!(msg.contains("actions[0].values"), "{msg}");
    let (code, _) = code_and_message(client.step(&env.id, vec![], false, false).await);
    assert_eq!(code, Code::InvalidArgument);
    let (code, msg) = code_and_message(
        client
            .step(&env.id, vec![vec![0.0; 8]; 51], false, false)
            .await,
    );
    assert_eq!(code, Code::ResourceExhausted);
    assert!(msg.contains("limits.max_actions_per_step"), "{msg}");
    let (code, msg) = code_and_message(client.step("nope", vec![vec![0.0; 8]], false, false).await);
    assert_eq!(
        (code, msg.as_str()),
        (Code::NotFound, "environment 'nope' not found")
    );
    let (code, msg) = code_and_message(
        client
            .reset_environment(&env.id, vec![0.0; 3], vec![0.0; 14])
            .await,
    );
    assert_eq!(code, Code::InvalidArgument);
    assert!(msg.starts_with("qpos: has 3 values"), "{msg}");

    // List, delete, then creation works again and creation errors name the field.
    let listed: Vec<String> = client
        .list_environments()
        .await?
        .into_iter()
        .map(|e| e.id)
        .collect();
    assert_eq!(
        listed,
        vec![env.id.clone(), other.id.clone()],
        "creation order"
    );
    client.delete_environment(&other.id).await?;
    let (code, _) = code_and_message(client.delete_environment(&other.id).await);
    assert_eq!(code, Code::NotFound);
    let (code, msg) = code_and_message(
        client
            .create_environment(create(builtin_arena("maze9"), 150, 0))
            .await,
    );
    assert_eq!(code, Code::InvalidArgument);
    assert!(msg.contains("maze9") && msg.contains("cross"), "{msg}");
    let (code, msg) = code_and_message(
        client
            .create_environment(create(builtin_arena("free"), 31, 0))
            .await,
    );
    assert_eq!(code, Code::InvalidArgument);
    assert!(msg.starts_with("gear"), "{msg}");
    let rows = vec!["111".to_owned(), "1r2".to_owned(), "111".to_owned()];
    let (code, msg) = code_and_message(
        client
            .create_environment(create(maze_arena(rows, 0.0, 0.0), 150, 0))
            .await,
    );
    assert_eq!(code, Code::InvalidArgument);
    assert!(msg.starts_with("arena.maze.rows"), "{msg}");
    let (code, msg) = code_and_message(
        client
            .create_environment(proto::CreateEnvironmentRequest::default())
            .await,
    );
    assert_eq!(code, Code::InvalidArgument);
    assert!(msg.starts_with("arena: is required"), "{msg}");
    let rows = vec!["111".to_owned(), "1r1".to_owned(), "111".to_owned()];
    let maze = client
        .create_environment(create(maze_arena(rows, 2.0, 0.5), 30, 1))
        .await?;
    assert_eq!((maze.arena.as_str(), maze.gear), ("custom-maze", 30));

    let arenas = client.list_arenas().await?;
    assert!(arenas.iter().any(|a| a.name == "skull" && a.maze.is_some()));

    server.shutdown().await?;
    Ok(())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn reflection_lists_services() -> anyhow::Result<()> {
    use tonic_reflection::pb::v1::ServerReflectionRequest;
    use tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient;
    use tonic_reflection::pb::v1::server_reflection_request::MessageRequest;
    use tonic_reflection::pb::v1::server_reflection_response::MessageResponse;

    let (server, client, _dir) = start(1).await?;
    let channel = tonic::transport::Endpoint::from_shared(client.url().to_owned())?
        .connect()
        .await?;
    let mut refl = ServerReflectionClient::new(channel);
    let req = ServerReflectionRequest {
        host: String::new(),
        message_request: Some(MessageRequest::ListServices(String::new())),
    };
    let mut stream = refl
        .server_reflection_info(tokio_stream::iter(vec![req]))
        .await?
        .into_inner();
    let resp = stream.message().await?.and_then(|r| r.message_response);
    let names: Vec<String> = match resp {
        Some(MessageResponse::ListServicesResponse(l)) => {
            l.service.into_iter().map(|s| s.name).collect()
        }
        other => anyhow::bail!("unexpected reflection answer {other:?}"),
    };
    for want in ["hrl.v1.EnvironmentService", "grpc.health.v1.Health"] {
        assert!(
            names.iter().any(|n| n == want),
            "{want} missing from {names:?}"
        );
    }
    server.shutdown().await?;
    Ok(())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn shutdown_stops_workers_and_refuses_calls() -> anyhow::Result<()> {
    let (server, client, _dir) = start(4).await?;
    let env = client
        .create_environment(create(builtin_arena("free"), 150, 0))
        .await?;
    client
        .step(&env.id, vec![vec![0.0; 8]; 10], false, true)
        .await?;
    server.shutdown().await?;
    let after = client.list_environments().await;
    assert!(
        matches!(
            after,
            Err(ClientError::Connect { .. })
                | Err(ClientError::Rpc {
                    code: Code::Unavailable,
                    ..
                })
        ),
        "a call after the shutdown got {after:?}, not UNAVAILABLE or a refused connection"
    );
    Ok(())
}
