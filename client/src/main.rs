//! `hrl`: the command-line client of hrl-server.
//!
//! Human-readable output by default; with `--json` every command prints exactly one JSON
//! document on stdout. Errors go to stderr as `error: CODE: message` with exit code 1.

#[macro_use]
mod output;
mod agent_cmd;
mod batch_cmd;
mod behaviours_cmd;
mod env_cmd;
mod input;
mod op_cmd;
mod progress;
mod render;
mod table;
mod video_cmd;

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context as _, bail};
use clap::{Parser, Subcommand};
use hrl_client::{Client, ConnectOptions, ServingStatus, TOKEN_ENV};
use render::{Line, show};

#[derive(Debug, Parser)]
#[command(name = "hrl", version, about = "Command-line client for hrl-server")]
struct Cli {
    /// Server URL.
    #[arg(
        long,
        global = true,
        env = "HRL_SERVER",
        default_value = "http://127.0.0.1:50051"
    )]
    server: String,
    /// Print exactly one JSON document on stdout instead of text.
    #[arg(long, global = true)]
    json: bool,
    /// File holding the server's bearer token (sent as `authorization: Bearer <token>`).
    /// Without it, the token is read from the HRL_TOKEN environment variable, if set.
    #[arg(long, global = true, value_name = "FILE")]
    token_file: Option<PathBuf>,
    /// PEM CA certificate that signed the server's TLS certificate (needs an https:// URL;
    /// without it, https:// uses the system roots).
    #[arg(long, global = true, value_name = "FILE")]
    ca_file: Option<PathBuf>,
    /// Host name to verify the server's certificate against, when it differs from the URL's.
    #[arg(long, global = true, value_name = "NAME")]
    tls_domain: Option<String>,
    /// Deadline of each call in seconds (the server stops the call's work at it).
    #[arg(long, global = true, value_name = "SECONDS")]
    timeout: Option<f64>,
    #[command(subcommand)]
    command: Command,
}

impl Cli {
    /// Connection options from the flags and HRL_TOKEN (`--token-file` wins over HRL_TOKEN).
    fn connect_options(&self) -> anyhow::Result<ConnectOptions> {
        let token = match &self.token_file {
            Some(path) => Some(ConnectOptions::read_token_file(path)?),
            None => std::env::var(TOKEN_ENV)
                .ok()
                .filter(|t| !t.trim().is_empty()),
        };
        let ca_pem = match &self.ca_file {
            Some(path) => Some(
                std::fs::read(path)
                    .with_context(|| format!("--ca-file {}: cannot read", path.display()))?,
            ),
            None => None,
        };
        let timeout = match self.timeout {
            None => None,
            Some(t) if t.is_finite() && t > 0.0 => Some(std::time::Duration::from_secs_f64(t)),
            Some(t) => bail!("--timeout {t}: must be a positive number of seconds"),
        };
        Ok(ConnectOptions {
            token,
            ca_pem,
            tls_domain: self.tls_domain.clone(),
            timeout,
            connect_timeout: None,
        })
    }
}

#[derive(Debug, Subcommand)]
enum Command {
    /// grpc.health.v1 check; exits 0 only when the service is SERVING.
    Health {
        /// Service to check ("" is the whole server, or e.g. hrl.v1.EnvironmentService).
        #[arg(long, default_value = "")]
        service: String,
    },
    /// Remote Ant environments.
    #[command(subcommand)]
    Env(env_cmd::EnvCommand),
    /// Behaviour libraries: train (a long-running operation), list, show, evaluate, delete.
    #[command(subcommand, alias = "behaviors")]
    Behaviours(behaviours_cmd::BehavioursCommand),
    /// Long-running operations (training jobs).
    #[command(subcommand)]
    Op(op_cmd::OpCommand),
    /// Agents: train dynamics, create, explore (grow the graph), graph pictures, navigate.
    #[command(subcommand)]
    Agent(agent_cmd::AgentCommand),
    /// Videos recorded of explorations and navigations: list, download, delete.
    #[command(subcommand)]
    Video(video_cmd::VideoCommand),
    /// Experiment batches: many task × seed runs (submit, watch, results, list, cancel).
    #[command(subcommand)]
    Batch(batch_cmd::BatchCommand),
    /// The paper's experiments: run one task over seeds as a batch and print the results.
    #[command(subcommand)]
    Experiment(batch_cmd::ExperimentCommand),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let runtime = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("error: cannot start the tokio runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    let as_json = cli.json;
    match runtime.block_on(run(cli)) {
        Ok(code) => code,
        Err(e) if as_json => {
            // One JSON document on stderr, so that scripts read errors the way they read output.
            let code = e
                .chain()
                .find_map(|c| c.downcast_ref::<hrl_client::ClientError>())
                .and_then(hrl_client::ClientError::code)
                .map(hrl_client::code_name);
            eprintln!(
                "{}",
                serde_json::json!({ "error": { "code": code, "message": format!("{e:#}") } })
            );
            ExitCode::FAILURE
        }
        Err(e) => {
            // ClientError already reads "CODE: message"; context chains add what we were doing.
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

async fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    let client = Client::connect_with(&cli.server, &cli.connect_options()?).await?;
    let as_json = cli.json;
    match cli.command {
        Command::Health { service } => {
            let status = client.health(&service).await?;
            let name = status.as_str_name();
            let health = serde_json::json!({ "service": service, "status": name });
            show(&Line(name.to_owned(), health), as_json);
            Ok(if status == ServingStatus::Serving {
                ExitCode::SUCCESS
            } else {
                ExitCode::FAILURE
            })
        }
        Command::Env(cmd) => env_cmd::env_command(&client, cmd, as_json).await,
        Command::Behaviours(cmd) => behaviours_cmd::behaviours_command(&client, cmd, as_json).await,
        Command::Op(cmd) => op_cmd::op_command(&client, cmd, as_json).await,
        Command::Agent(cmd) => agent_cmd::agent_command(&client, cmd, as_json).await,
        Command::Video(cmd) => video_cmd::video_command(&client, cmd, as_json).await,
        Command::Batch(cmd) => batch_cmd::batch_command(&client, cmd, as_json).await,
        Command::Experiment(cmd) => batch_cmd::experiment_command(&client, cmd, as_json).await,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use behaviours_cmd::BehavioursCommand;
    use clap::CommandFactory as _;
    use env_cmd::EnvCommand;

    #[test]
    fn connection_flags() {
        let cli = Cli::try_parse_from([
            "hrl",
            "--timeout",
            "2.5",
            "--ca-file",
            "/nonexistent/ca.pem",
            "health",
        ]);
        let cli = cli.unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(cli.timeout, Some(2.5));
        // The CA file is read when connecting: a missing one names the flag.
        let Err(err) = cli.connect_options() else {
            panic!("a missing --ca-file was accepted");
        };
        assert!(err.to_string().contains("--ca-file"), "{err}");
        // `--timeout -1` reads as an unknown flag; `--timeout=-1` reaches the check.
        let cli = Cli::try_parse_from(["hrl", "--timeout=-1", "env", "list"]);
        let cli = cli.unwrap_or_else(|e| panic!("{e}"));
        let Err(err) = cli.connect_options() else {
            panic!("a negative --timeout was accepted");
        };
        assert!(err.to_string().contains("--timeout"), "{err}");
    }

    #[test]
    fn cli_is_consistent() {
        Cli::command().debug_assert();
    }

    #[test]
    fn parses_contract_commands() {
        let c = Cli::try_parse_from([
            "hrl", "--json", "env", "create", "--arena", "cross", "--gear", "30", "--seed", "7",
        ]);
        assert!(c.is_ok(), "{c:?}");
        let c = Cli::try_parse_from([
            "hrl", "env", "reset", "e1", "--qpos", "-0.5,1,2", "--qvel", "0,-1",
        ])
        .map(|c| c.command);
        match c {
            Ok(Command::Env(EnvCommand::Reset { qpos, qvel, .. })) => {
                assert_eq!(qpos, vec![-0.5, 1.0, 2.0]);
                assert_eq!(qvel, vec![0.0, -1.0]);
            }
            other => panic!("unexpected {other:?}"),
        }
        // --arena and --map are exclusive, one is required.
        assert!(Cli::try_parse_from(["hrl", "env", "create"]).is_err());
        assert!(
            Cli::try_parse_from(["hrl", "env", "create", "--arena", "x", "--map", "f"]).is_err()
        );
        assert!(
            Cli::try_parse_from(["hrl", "env", "step", "e", "--actions", "-", "--raw"]).is_ok()
        );
    }

    #[test]
    fn parses_behaviour_and_op_commands() {
        let c = Cli::try_parse_from(["hrl", "behaviours", "train", "--spec", "s.json", "--watch"])
            .map(|c| c.command);
        assert!(
            matches!(
                c,
                Ok(Command::Behaviours(BehavioursCommand::Train {
                    watch: true,
                    ..
                }))
            ),
            "{c:?}"
        );
        let c = Cli::try_parse_from(["hrl", "behaviours", "evaluate", "lib-1", "--rollouts", "2"])
            .map(|c| c.command);
        match c {
            Ok(Command::Behaviours(BehavioursCommand::Evaluate {
                rollouts, steps, ..
            })) => assert_eq!((rollouts, steps), (2, 100)),
            other => panic!("unexpected {other:?}"),
        }
        for args in [
            &["hrl", "behaviours", "list"][..],
            &["hrl", "behaviours", "show", "lib-1"],
            &["hrl", "behaviours", "delete", "lib-1"],
            &["hrl", "op", "list"],
            &["hrl", "op", "get", "op-1"],
            &["hrl", "op", "watch", "op-1"],
            &["hrl", "op", "cancel", "op-1", "--no-wait"],
        ] {
            assert!(Cli::try_parse_from(args).is_ok(), "{args:?}");
        }
        assert!(Cli::try_parse_from(["hrl", "behaviours", "train"]).is_err());
    }
}
