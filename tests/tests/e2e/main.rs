//! End-to-end tests: each test starts its own real `hrl-server` on `127.0.0.1:0` (see
//! `hrl_tests::TestServer`) and talks to it the way users do. One test binary (instead of one
//! per file) keeps the link time down on small machines.
//!
//! Async tests use a multi-thread runtime on purpose: when a test ends, `TestServer`'s
//! (synchronous) drop sends SIGTERM and waits, and only a worker thread can keep driving the
//! test's client connections meanwhile, so they answer the server's HTTP/2 GOAWAY and the
//! server stops at once instead of waiting out its shutdown grace period.
//!
//! Needs `cargo build --bins` and `scripts/setup-test-venv.sh` first (`make test` runs both);
//! without them the tests fail with a message saying so, they never skip.

mod access;
mod agents;
mod bad_input;
mod batches;
mod behaviours;
mod cli;
mod client;
mod connections;
mod deadlines;
mod grpcurl;
mod gymnasium;
mod hostile;
mod kubernetes;
mod load;
mod metrics;
mod python;
mod render;
mod shutdown;
mod slurm;
mod tensorboard;
mod videos;
