//! Access control end to end: bearer-token auth (from `HRL_AUTH_TOKEN` and from
//! `auth.token_file`) through hrl-client, the `hrl` CLI and grpcurl, and TLS with a
//! self-signed certificate generated at test time.

use std::sync::Arc;

use hrl_client::{Client, ClientError, ConnectOptions, ServingStatus, builtin_arena, proto};
use hrl_tests::{TestServer, TestTls};
use tonic::Code;

const TOKEN: &str = "e2e-token-5f1c0a9d3b";

fn create_request() -> proto::CreateEnvironmentRequest {
    proto::CreateEnvironmentRequest {
        arena: Some(builtin_arena("free")),
        gear: 150,
        seed: 1,
        contact_forces: false,
        ..Default::default()
    }
}

fn expect_code<T: std::fmt::Debug>(
    r: Result<T, ClientError>,
    code: Code,
    needle: &str,
) -> anyhow::Result<()> {
    match r {
        Err(ClientError::Rpc { code: c, message }) if c == code => {
            anyhow::ensure!(
                message.contains(needle),
                "{code:?} message lacks {needle:?}: {message}"
            );
            Ok(())
        }
        other => anyhow::bail!("expected {code:?}, got {other:?}"),
    }
}

async fn client_with_token(server: &TestServer, token: Option<&str>) -> anyhow::Result<Client> {
    let opts = ConnectOptions {
        token: token.map(str::to_owned),
        ..server.connect_options()
    };
    Ok(Client::connect_with(&server.url(), &opts).await?)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 1)]
async fn bearer_token_guards_every_rpc_but_health_and_reflection() -> anyhow::Result<()> {
    let server = TestServer::builder().auth_token(TOKEN).start()?;

    // No token: UNAUTHENTICATED, and the message says which header to send.
    let anonymous = client_with_token(&server, None).await?;
    expect_code(
        anonymous.list_environments().await,
        Code::Unauthenticated,
        "authorization: Bearer <token>",
    )?;
    expect_code(
        anonymous.create_environment(create_request()).await,
        Code::Unauthenticated,
        "authorization",
    )?;
    expect_code(
        anonymous.list_operations().await,
        Code::Unauthenticated,
        "Bearer",
    )?;
    // Health needs no token (load balancers, Docker health checks).
    assert_eq!(anonymous.health("").await?, ServingStatus::Serving);

    // A wrong token, a token of a different length, and a wrong scheme.
    for bad in ["e2e-token-5f1c0a9d3c", "x", &format!("{TOKEN}{TOKEN}")] {
        let c = client_with_token(&server, Some(bad)).await?;
        expect_code(
            c.list_environments().await,
            Code::Unauthenticated,
            "invalid bearer token",
        )?;
    }

    // The right token: everything works.
    let client = server.client().await?;
    let env = client.create_environment(create_request()).await?;
    let out = client
        .step(&env.id, vec![vec![0.0; 8]; 5], false, true)
        .await?;
    assert_eq!(out.steps, 5);
    client.delete_environment(&env.id).await?;
    assert!(client.list_environments().await?.is_empty());

    // grpcurl: reflection works without a token, calls need -H.
    let addr = server.addr();
    let list = server.grpcurl(&[&addr, "list"])?.ok()?;
    assert!(list.stdout.contains("hrl.v1.EnvironmentService"), "{list}");
    let denied = server
        .grpcurl(&[&addr, "hrl.v1.EnvironmentService/ListEnvironments"])?
        .failed()?;
    assert!(denied.stderr.contains("Unauthenticated"), "{denied}");
    let header = format!("authorization: Bearer {TOKEN}");
    server
        .grpcurl(&[
            "-H",
            &header,
            &addr,
            "hrl.v1.EnvironmentService/ListEnvironments",
        ])?
        .ok()?;

    // The CLI: HRL_TOKEN, --token-file (which wins over HRL_TOKEN), and neither.
    let denied = server.hrl(&["env", "list"])?.failed()?;
    assert!(denied.stderr.contains("UNAUTHENTICATED"), "{denied}");
    server
        .hrl_env(&["env", "list"], &[("HRL_TOKEN", TOKEN)])?
        .ok()?;
    let dir = tempfile::tempdir()?;
    let file = dir.path().join("token");
    std::fs::write(&file, format!("{TOKEN}\n"))?;
    let file = file.to_string_lossy().into_owned();
    server
        .hrl_env(
            &["--token-file", &file, "env", "list"],
            &[("HRL_TOKEN", "wrong")],
        )?
        .ok()?;
    server.hrl(&["health"])?.ok()?;
    server.assert_serving()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 1)]
async fn token_from_config_file_and_env_precedence() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let file = dir.path().join("server-token");
    std::fs::write(&file, "from-the-file\n")?;
    let server = TestServer::builder()
        .config(serde_json::json!({ "auth": { "token_file": file } }))
        .start()?;
    client_with_token(&server, Some("from-the-file"))
        .await?
        .list_environments()
        .await?;
    expect_code(
        client_with_token(&server, None)
            .await?
            .list_environments()
            .await,
        Code::Unauthenticated,
        "authorization",
    )?;
    drop(server);

    // HRL_AUTH_TOKEN wins over auth.token_file.
    let server = TestServer::builder()
        .config(serde_json::json!({ "auth": { "token_file": file } }))
        .auth_token("from-the-env")
        .start()?;
    client_with_token(&server, Some("from-the-env"))
        .await?
        .list_environments()
        .await?;
    expect_code(
        client_with_token(&server, Some("from-the-file"))
            .await?
            .list_environments()
            .await,
        Code::Unauthenticated,
        "invalid",
    )?;
    Ok(())
}

#[test]
fn empty_or_missing_token_file_stops_start_up() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let file = dir.path().join("empty");
    std::fs::write(&file, "\n")?;
    let err = TestServer::builder()
        .config(serde_json::json!({ "auth": { "token_file": file } }))
        .start_failure()?;
    assert!(
        err.contains("auth.token_file") && err.contains("empty"),
        "{err}"
    );
    Ok(())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 1)]
async fn tls_with_a_self_signed_certificate() -> anyhow::Result<()> {
    let tls = Arc::new(TestTls::generate()?);
    let server = TestServer::builder()
        .tls(Arc::clone(&tls))
        .auth_token(TOKEN)
        .start()?;
    assert!(server.url().starts_with("https://"));

    // hrl-client over https, trusting the generated certificate.
    let client = server.client().await?;
    let env = client.create_environment(create_request()).await?;
    let out = client
        .step(&env.id, vec![vec![0.1; 8]; 3], false, false)
        .await?;
    assert_eq!(out.transitions.len(), 3);

    // The CLI (the harness adds --ca-file) and grpcurl (-cacert) over TLS.
    let listed = server
        .hrl_env(&["--json", "env", "list"], &[("HRL_TOKEN", TOKEN)])?
        .ok()?
        .json()?;
    assert_eq!(listed["environments"][0]["id"], env.id.as_str(), "{listed}");
    let addr = server.addr();
    let health = server
        .grpcurl(&[&addr, "grpc.health.v1.Health/Check"])?
        .ok()?;
    assert!(health.stdout.contains("SERVING"), "{health}");

    // Without the CA the certificate is not trusted; plaintext to a TLS port fails too.
    let untrusted = Client::connect(&server.url()).await.err();
    assert!(
        matches!(untrusted, Some(ClientError::Connect { .. })),
        "{untrusted:?}"
    );
    let plaintext = Client::connect(&format!("http://{addr}"))
        .await
        .map(|c| async move { c.health("").await });
    let plain_failed = match plaintext {
        Err(_) => true,
        Ok(call) => call.await.is_err(),
    };
    assert!(
        plain_failed,
        "a plaintext client must not reach a TLS server"
    );
    // A CA with an http:// URL is a usage error, not a silent plaintext connection.
    let opts = ConnectOptions {
        ca_pem: Some(tls.cert_pem().as_bytes().to_vec()),
        ..ConnectOptions::default()
    };
    assert!(matches!(
        Client::connect_with(&format!("http://{addr}"), &opts).await,
        Err(ClientError::InvalidUrl { .. })
    ));
    client.delete_environment(&env.id).await?;
    server.assert_serving()
}

#[test]
fn tls_config_errors_name_the_keys() -> anyhow::Result<()> {
    let tls = TestTls::generate()?;
    let err = TestServer::builder()
        .env("HRL__TLS__CERT_FILE", &tls.cert_file().to_string_lossy())
        .start_failure()?;
    assert!(err.contains("tls.key_file"), "{err}");
    // The certificate given as the key.
    let err = TestServer::builder()
        .env("HRL__TLS__CERT_FILE", &tls.cert_file().to_string_lossy())
        .env("HRL__TLS__KEY_FILE", &tls.cert_file().to_string_lossy())
        .start_failure()?;
    assert!(err.contains("tls.key_file"), "{err}");
    Ok(())
}

/// Owners (`auth.tokens_file`): each user's environments, agents, operations and batches are
/// its own. Another user's are PERMISSION_DENIED by id and missing from its listings; the
/// imported libraries are everybody's; an admin may use everything; every answer names the
/// owner; the single token (`HRL_AUTH_TOKEN`) still works, as the admin `admin`.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn each_user_owns_what_it_made_and_admins_see_everything() -> anyhow::Result<()> {
    let repo = hrl_tests::repo_root();
    let dir = tempfile::tempdir()?;
    let digest = |t: &str| {
        use sha2::Digest as _;
        hex::encode(sha2::Sha256::digest(t.as_bytes()))
    };
    let users = serde_json::json!({ "users": [
        { "name": "alice", "token_sha256": digest("alice-token") },
        { "name": "bob", "token_sha256": digest("bob-token") },
        { "name": "root", "token_sha256": digest("root-token"), "admin": true },
    ]});
    let file = dir.path().join("users.json");
    std::fs::write(&file, serde_json::to_vec(&users)?)?;
    let server = TestServer::builder()
        .auth_token(TOKEN)
        .config(serde_json::json!({
            "auth": { "tokens_file": file },
            "libraries": { "import_dirs": [repo.join("assets/libraries")] },
        }))
        .start()?;
    let alice = client_with_token(&server, Some("alice-token")).await?;
    let bob = client_with_token(&server, Some("bob-token")).await?;
    let root = client_with_token(&server, Some("root-token")).await?;
    let single = client_with_token(&server, Some(TOKEN)).await?;

    let env = alice
        .create_environment(proto::CreateEnvironmentRequest {
            arena: Some(builtin_arena("cross")),
            ..create_request()
        })
        .await?;
    assert_eq!(env.owner, "alice");
    let agent = alice.create_agent("gear150", &env.id, "").await?;
    assert_eq!(agent.owner, "alice");
    let op = alice.explore(&agent.id, 200).await?;
    let spec = serde_json::json!({ "library": "gear150", "runs": [
        { "task": "free_space", "seed": 0, "overrides": { "episodes": 1, "episode_steps": 5 } }
    ]});
    let batch = alice.submit_batch(&spec.to_string()).await?;
    assert_eq!(batch.owner, "alice");

    // Bob: denied by id, naming the owner, and none of it listed.
    let denied = "belongs to user 'alice'";
    expect_code(
        bob.step(&env.id, vec![vec![0.0; 8]], false, false).await,
        Code::PermissionDenied,
        denied,
    )?;
    expect_code(
        bob.delete_environment(&env.id).await,
        Code::PermissionDenied,
        denied,
    )?;
    expect_code(
        bob.get_agent(&agent.id).await,
        Code::PermissionDenied,
        denied,
    )?;
    expect_code(
        bob.explore(&agent.id, 10).await,
        Code::PermissionDenied,
        denied,
    )?;
    expect_code(
        bob.get_operation(&op.id).await,
        Code::PermissionDenied,
        denied,
    )?;
    expect_code(
        bob.cancel_operation(&op.id).await,
        Code::PermissionDenied,
        denied,
    )?;
    expect_code(
        bob.get_batch(&batch.id).await,
        Code::PermissionDenied,
        denied,
    )?;
    expect_code(
        bob.delete_batch(&batch.id).await,
        Code::PermissionDenied,
        denied,
    )?;
    expect_code(
        bob.create_agent("gear150", &env.id, "").await,
        Code::PermissionDenied,
        denied,
    )?;
    assert!(bob.list_environments().await?.is_empty());
    assert!(bob.list_agents().await?.is_empty());
    assert!(bob.list_batches().await?.is_empty());
    assert!(
        bob.list_operations().await?.iter().all(|o| o.id != op.id),
        "bob lists alice's operation"
    );
    // The imported libraries are everybody's.
    assert!(
        bob.list_libraries()
            .await?
            .iter()
            .any(|l| l.id == "gear150")
    );
    let bobs = bob.create_environment(create_request()).await?;
    assert_eq!(bob.list_environments().await?.len(), 1);

    // Alice sees hers with their owner; admins see everything.
    let op = alice.get_operation(&op.id).await?;
    assert_eq!(op.owner, "alice");
    assert_eq!(alice.list_environments().await?.len(), 1);
    for admin in [&root, &single] {
        assert_eq!(admin.list_environments().await?.len(), 2);
        assert_eq!(admin.get_agent(&agent.id).await?.owner, "alice");
        assert_eq!(admin.get_batch(&batch.id).await?.owner, "alice");
    }
    root.delete_environment(&bobs.id).await?;

    // A library alice trains is hers until she shares it; sharing lets bob use it, not delete
    // or unshare it. What nobody owns only admins may delete.
    let spec = hrl_tests::tiny_library_spec("alices", 2, 200, 100, 100);
    let training = alice.train_library(&spec.to_string()).await?;
    let trained = alice.wait_operation(&training.id, |_| {}).await?;
    let lib = trained.library_id.clone();
    anyhow::ensure!(!lib.is_empty(), "no library: {trained:?}");
    let mine = alice.get_library(&lib, false).await?;
    assert_eq!((mine.owner.as_str(), mine.shared), ("alice", false));
    expect_code(
        bob.get_library(&lib, false).await,
        Code::PermissionDenied,
        denied,
    )?;
    expect_code(
        bob.share_library(&lib, true).await,
        Code::PermissionDenied,
        denied,
    )?;
    assert!(alice.share_library(&lib, true).await?.shared);
    let seen = bob.get_library(&lib, false).await?;
    assert_eq!((seen.owner.as_str(), seen.shared), ("alice", true));
    assert!(bob.list_libraries().await?.iter().any(|l| l.id == lib));
    expect_code(
        bob.delete_library(&lib).await,
        Code::PermissionDenied,
        denied,
    )?;
    expect_code(
        bob.share_library(&lib, false).await,
        Code::PermissionDenied,
        denied,
    )?;
    expect_code(
        bob.delete_library("gear150").await,
        Code::PermissionDenied,
        "only admins may",
    )?;
    expect_code(
        alice.share_library("gear150", false).await,
        Code::FailedPrecondition,
        "everybody's already",
    )?;
    assert!(!alice.share_library(&lib, false).await?.shared);
    expect_code(
        bob.get_library(&lib, false).await,
        Code::PermissionDenied,
        denied,
    )?;
    assert!(bob.list_libraries().await?.iter().all(|l| l.id != lib));
    alice.delete_library(&lib).await?;
    server.assert_serving()
}
