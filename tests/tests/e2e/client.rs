//! hrl-client (async and blocking) against a real server.

use hrl_client::{BlockingClient, Client, ServingStatus, builtin_arena, maze_arena, proto};
use hrl_tests::{TestServer, random_actions};

/// Gymnasium Ant-v5 sizes (the state split's documented dimensions).
const NQ: usize = 15;
const NV: usize = 14;
const ACTION_DIM: usize = 8;
const LOW_DIM: usize = 27;
const LOW_DIM_CONTACT: usize = 27 + 78;

fn create_request(
    arena: proto::ArenaSpec,
    gear: u32,
    seed: u64,
) -> proto::CreateEnvironmentRequest {
    proto::CreateEnvironmentRequest {
        arena: Some(arena),
        gear,
        seed,
        contact_forces: false,
        ..Default::default()
    }
}

fn check_layout(env: &proto::Environment, low_dim: usize) -> anyhow::Result<proto::StateLayout> {
    let layout = env
        .layout
        .clone()
        .ok_or_else(|| anyhow::anyhow!("environment {} has no layout", env.id))?;
    assert_eq!(layout.low.len(), low_dim, "s^l names: {:?}", layout.low);
    assert_eq!(layout.mid.len(), 7, "s^m names: {:?}", layout.mid);
    assert_eq!(layout.high.len(), 2, "s^h names: {:?}", layout.high);
    assert_eq!(layout.action_dim as usize, ACTION_DIM);
    assert_eq!(layout.nq as usize, NQ);
    assert_eq!(layout.nv as usize, NV);
    Ok(layout)
}

fn check_observation(
    o: Option<&proto::Observation>,
    layout: &proto::StateLayout,
) -> anyhow::Result<()> {
    let o = o.ok_or_else(|| anyhow::anyhow!("missing observation"))?;
    assert_eq!(o.low.len(), layout.low.len(), "s^l length");
    assert_eq!(o.mid.len(), layout.mid.len(), "s^m length");
    assert_eq!(o.high.len(), layout.high.len(), "s^h length");
    assert!(
        o.low
            .iter()
            .chain(&o.mid)
            .chain(&o.high)
            .all(|v| v.is_finite()),
        "non-finite observation: {o:?}"
    );
    // s^h is the torso x-y, which is also the head of s^m.
    assert_eq!(o.high[..], o.mid[..2], "s^h must equal s^m[0..2]");
    Ok(())
}

/// The observation is a pure function of (qpos, qvel): s^m = qpos[0..7], s^h = qpos[0..2],
/// s^l = qpos[2..] ++ qvel (no contact forces).
fn check_split(state: &proto::EnvironmentState) -> anyhow::Result<()> {
    let o = state
        .observation
        .as_ref()
        .ok_or_else(|| anyhow::anyhow!("no observation"))?;
    let raw = state
        .raw
        .as_ref()
        .ok_or_else(|| anyhow::anyhow!("no raw state"))?;
    assert_eq!(raw.qpos.len(), NQ);
    assert_eq!(raw.qvel.len(), NV);
    assert_eq!(o.mid[..], raw.qpos[..7]);
    assert_eq!(o.high[..], raw.qpos[..2]);
    let low: Vec<f64> = raw.qpos[2..].iter().chain(&raw.qvel).copied().collect();
    assert_eq!(o.low, low);
    Ok(())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 1)]
async fn async_client_full_lifecycle() -> anyhow::Result<()> {
    let server = TestServer::start()?;
    let client = Client::connect(&server.url()).await?;
    assert_eq!(client.health("").await?, ServingStatus::Serving);
    assert_eq!(
        client.health(hrl_client::ENVIRONMENT_SERVICE).await?,
        ServingStatus::Serving
    );

    // Built-in cross maze.
    let env = client
        .create_environment(create_request(builtin_arena("cross"), 150, 7))
        .await?;
    assert!(!env.id.is_empty());
    assert_eq!(env.arena, "cross");
    assert_eq!(env.gear, 150);
    assert_eq!(env.seed, 7);
    assert_eq!((env.steps, env.falls), (0, 0));
    assert_eq!(
        (env.start_x, env.start_y),
        (0.0, 0.0),
        "the cross starts at the origin"
    );
    let layout = check_layout(&env, LOW_DIM)?;

    let initial = client.get_environment_state(&env.id).await?;
    assert_eq!(initial.id, env.id);
    check_observation(initial.observation.as_ref(), &layout)?;
    check_split(&initial)?;
    let xy = &initial
        .observation
        .as_ref()
        .map(|o| o.high.clone())
        .unwrap_or_default();
    assert!(
        xy[0].abs() < 0.2 && xy[1].abs() < 0.2,
        "reset noise is small: {xy:?}"
    );

    // A batch of random actions: one transition per action, counters add up.
    let n = 60;
    let out = client
        .step(&env.id, random_actions(n, ACTION_DIM, 1), false, false)
        .await?;
    assert_eq!(out.transitions.len(), n);
    for t in &out.transitions {
        check_observation(t.observation.as_ref(), &layout)?;
        assert!(t.raw.is_none(), "raw state only with include_raw");
    }
    assert_eq!(out.steps, n as u64);
    let fell = out.transitions.iter().filter(|t| t.fell).count() as u64;
    assert_eq!(out.falls, fell, "falls counter = transitions marked fell");

    // include_raw + last_only: one transition with qpos/qvel.
    let out2 = client
        .step(&env.id, random_actions(10, ACTION_DIM, 2), true, true)
        .await?;
    assert_eq!(out2.transitions.len(), 1);
    let raw = out2.transitions[0]
        .raw
        .as_ref()
        .ok_or_else(|| anyhow::anyhow!("no raw"))?;
    assert_eq!((raw.qpos.len(), raw.qvel.len()), (NQ, NV));
    assert_eq!(out2.steps, n as u64 + 10);
    assert!(out2.falls >= out.falls);

    // Get state: same counters, same last observation as the batch reported.
    let state = client.get_environment_state(&env.id).await?;
    assert_eq!(state.steps, out2.steps);
    assert_eq!(state.falls, out2.falls);
    assert_eq!(state.observation, out2.transitions[0].observation);
    assert_eq!(state.raw.as_ref(), Some(raw));
    check_split(&state)?;

    // Reset to a chosen state and read it back exactly.
    let mut qpos = vec![0.0; NQ];
    qpos[0] = 1.25;
    qpos[1] = -0.5;
    qpos[2] = 0.7;
    qpos[3] = 1.0; // identity quaternion
    // Hips at 0.1 rad; ankles inside their ranges (legs 1 and 4 bend up, 2 and 3 down).
    qpos[7..].copy_from_slice(&[0.1, 0.6, 0.1, -0.6, 0.1, -0.6, 0.1, 0.6]);
    let qvel: Vec<f64> = (0..NV).map(|i| 0.01 * i as f64).collect();
    let reset = client
        .reset_environment(&env.id, qpos.clone(), qvel.clone())
        .await?;
    let raw = reset
        .raw
        .as_ref()
        .ok_or_else(|| anyhow::anyhow!("reset returned no raw"))?;
    assert_eq!(raw.qpos, qpos);
    assert_eq!(raw.qvel, qvel);
    check_split(&reset)?;
    let again = client.get_environment_state(&env.id).await?;
    assert_eq!(again.raw.as_ref().map(|r| &r.qpos), Some(&qpos));
    assert_eq!(again.raw.as_ref().map(|r| &r.qvel), Some(&qvel));
    // Counters count since creation: a reset does not clear them.
    assert_eq!(again.steps, out2.steps);

    // A seeded random reset works too (both empty).
    let seeded = client.reset_environment(&env.id, vec![], vec![]).await?;
    check_split(&seeded)?;

    // Free space, gear 30, and a user map.
    let free = client
        .create_environment(create_request(builtin_arena("free"), 30, 1))
        .await?;
    assert_eq!(free.arena, "free");
    assert_eq!(free.gear, 30);
    check_layout(&free, LOW_DIM)?;
    let rows: Vec<String> = ["11111", "1r001", "10101", "100g1", "11111"]
        .iter()
        .map(|s| (*s).to_owned())
        .collect();
    let maze = client
        .create_environment(create_request(maze_arena(rows, 2.0, 0.5), 0, 3))
        .await?;
    assert_eq!(maze.arena, "custom-maze");
    assert_eq!(maze.gear, 150, "gear 0 means 150");
    // Gymnasium-Robotics convention: x = (col + 0.5)·scale − width·scale/2,
    // y = height·scale/2 − (row + 0.5)·scale; `r` at row 1, col 1 of a 5×5 map, scale 2.
    assert_eq!((maze.start_x, maze.start_y), (-2.0, 2.0));
    let ms = client.get_environment_state(&maze.id).await?;
    let mxy = ms.observation.map(|o| o.high).unwrap_or_default();
    assert!(
        (mxy[0] - maze.start_x).abs() < 0.2 && (mxy[1] - maze.start_y).abs() < 0.2,
        "the ant starts at the r cell: {mxy:?}"
    );
    let mout = client
        .step(&maze.id, random_actions(20, ACTION_DIM, 4), false, true)
        .await?;
    assert_eq!(mout.steps, 20);

    // Contact forces add 78 dims to s^l.
    let cf = client
        .create_environment(proto::CreateEnvironmentRequest {
            arena: Some(builtin_arena("free")),
            gear: 150,
            seed: 0,
            contact_forces: true,
            ..Default::default()
        })
        .await?;
    let cf_layout = check_layout(&cf, LOW_DIM_CONTACT)?;
    let cf_out = client
        .step(&cf.id, random_actions(5, ACTION_DIM, 5), false, false)
        .await?;
    for t in &cf_out.transitions {
        check_observation(t.observation.as_ref(), &cf_layout)?;
    }

    // List shows all four with their counters.
    let list = client.list_environments().await?;
    let ids: Vec<&str> = list.iter().map(|e| e.id.as_str()).collect();
    for id in [&env.id, &free.id, &maze.id, &cf.id] {
        assert!(ids.contains(&id.as_str()), "{id} missing from {ids:?}");
    }
    let listed = list
        .iter()
        .find(|e| e.id == env.id)
        .ok_or_else(|| anyhow::anyhow!("gone"))?;
    assert_eq!(listed.steps, out2.steps);
    assert_eq!(listed.arena, "cross");

    // Delete, then every call on it is NOT_FOUND and list no longer shows it.
    client.delete_environment(&env.id).await?;
    let err = client.get_environment_state(&env.id).await.err();
    assert_eq!(
        err.as_ref().and_then(|e| e.code()),
        Some(tonic::Code::NotFound),
        "{err:?}"
    );
    let err = client
        .step(&env.id, random_actions(1, ACTION_DIM, 0), false, false)
        .await
        .err();
    assert_eq!(
        err.as_ref().and_then(|e| e.code()),
        Some(tonic::Code::NotFound),
        "{err:?}"
    );
    let err = client.delete_environment(&env.id).await.err();
    assert_eq!(
        err.as_ref().and_then(|e| e.code()),
        Some(tonic::Code::NotFound),
        "{err:?}"
    );
    let list = client.list_environments().await?;
    assert!(list.iter().all(|e| e.id != env.id));
    assert_eq!(list.len(), 3);

    // Built-in arenas are listed with their maps.
    let arenas = client.list_arenas().await?;
    let names: Vec<&str> = arenas.iter().map(|a| a.name.as_str()).collect();
    for name in [
        "free",
        "cross",
        "skull",
        "complex",
        "antmaze-umaze",
        "antmaze-medium",
        "antmaze-large",
    ] {
        assert!(names.contains(&name), "{name} missing from {names:?}");
    }
    let skull = arenas
        .iter()
        .find(|a| a.name == "skull")
        .and_then(|a| a.maze.clone());
    assert_eq!(
        skull.map(|m| m.rows).unwrap_or_default(),
        [
            "1111111", "1g010g1", "1010101", "100r001", "1101011", "1g000g1", "1111111"
        ]
    );
    server.assert_serving()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 1)]
async fn same_seed_and_actions_give_the_same_trajectory() -> anyhow::Result<()> {
    let server = TestServer::start()?;
    let client = Client::connect(&server.url()).await?;
    let a = client
        .create_environment(create_request(builtin_arena("free"), 150, 42))
        .await?;
    let b = client
        .create_environment(create_request(builtin_arena("free"), 150, 42))
        .await?;
    let c = client
        .create_environment(create_request(builtin_arena("free"), 150, 43))
        .await?;
    let actions = random_actions(40, ACTION_DIM, 9);
    let ra = client.step(&a.id, actions.clone(), true, false).await?;
    let rb = client.step(&b.id, actions.clone(), true, false).await?;
    let rc = client.step(&c.id, actions, true, false).await?;
    assert_eq!(
        ra.transitions, rb.transitions,
        "same seed, same actions, same trajectory"
    );
    assert_ne!(
        ra.transitions, rc.transitions,
        "another seed starts elsewhere"
    );
    Ok(())
}

#[test]
fn blocking_client_lifecycle() -> anyhow::Result<()> {
    let server = TestServer::start()?;
    let client = BlockingClient::connect(&server.url())?;
    assert_eq!(client.health("")?, ServingStatus::Serving);
    let env = client.create_environment(create_request(builtin_arena("cross"), 150, 1))?;
    let layout = check_layout(&env, LOW_DIM)?;
    let out = client.step(&env.id, random_actions(25, ACTION_DIM, 3), false, false)?;
    assert_eq!(out.transitions.len(), 25);
    assert_eq!(out.steps, 25);
    for t in &out.transitions {
        check_observation(t.observation.as_ref(), &layout)?;
    }
    let state = client.get_environment_state(&env.id)?;
    assert_eq!(state.steps, 25);
    check_split(&state)?;
    let qpos = state
        .raw
        .as_ref()
        .map(|r| r.qpos.clone())
        .unwrap_or_default();
    let qvel = vec![0.0; NV];
    let reset = client.reset_environment(&env.id, qpos.clone(), qvel.clone())?;
    assert_eq!(reset.raw.as_ref().map(|r| &r.qpos), Some(&qpos));
    assert_eq!(reset.raw.as_ref().map(|r| &r.qvel), Some(&qvel));
    assert!(client.list_environments()?.iter().any(|e| e.id == env.id));
    client.delete_environment(&env.id)?;
    let err = client.get_environment_state(&env.id).err();
    assert_eq!(
        err.as_ref().and_then(|e| e.code()),
        Some(tonic::Code::NotFound),
        "{err:?}"
    );
    assert!(client.list_environments()?.is_empty());
    Ok(())
}
