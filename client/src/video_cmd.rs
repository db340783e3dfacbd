//! `hrl video ...`, and the `--video` options of `hrl agent explore` and `hrl agent navigate`.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context as _, bail};
use clap::{Args, Subcommand};
use hrl_client::{Client, json, proto};
use serde_json::json;

use crate::render::{Line, List, show};

/// A video to record beside an exploration or a navigation.
#[derive(Debug, Args)]
pub struct VideoArgs {
    /// Record a video and write the MP4 here (H.264; the server keeps a copy: `hrl video list`).
    #[arg(long)]
    pub video: Option<PathBuf>,
    /// The video's camera: top (the arena from above), track, gymnasium or the model's.
    #[arg(long, default_value = "top", requires = "video")]
    pub camera: String,
    /// Frame size WIDTHxHEIGHT in pixels (even numbers).
    #[arg(long, default_value = "480x480", requires = "video")]
    pub video_size: String,
    /// Playback frames per second.
    #[arg(long, default_value_t = 30, requires = "video")]
    pub fps: u32,
    /// A frame every this many environment steps.
    #[arg(long, default_value_t = 2, requires = "video")]
    pub stride: u32,
    /// Leave out the graph and the plan (drawn into every frame by default).
    #[arg(long, requires = "video")]
    pub no_overlay: bool,
}

impl VideoArgs {
    /// The request's VideoOptions (None without --video).
    pub fn options(&self) -> anyhow::Result<Option<proto::VideoOptions>> {
        if self.video.is_none() {
            return Ok(None);
        }
        let parsed = self
            .video_size
            .split_once(['x', 'X'])
            .and_then(|(w, h)| Some((w.trim().parse().ok()?, h.trim().parse().ok()?)));
        let Some((width, height)) = parsed else {
            bail!(
                "--video-size must be WIDTHxHEIGHT, e.g. 480x480, got {:?}",
                self.video_size
            );
        };
        Ok(Some(proto::VideoOptions {
            camera: self.camera.clone(),
            width,
            height,
            fps: self.fps,
            stride: self.stride,
            no_overlay: self.no_overlay,
        }))
    }
}

/// Downloads `video` to `path` and says so on stderr (stdout keeps the command's own output).
pub async fn save(client: &Client, video: &proto::Video, path: &Path) -> anyhow::Result<()> {
    client
        .download_video(&video.id, path)
        .await
        .with_context(|| format!("downloading video {} to {}", video.id, path.display()))?;
    eprintln!(
        "video {} ({} frames, {:.1} s, {:.1} MB) written to {}",
        video.id,
        video.frames,
        video.duration_seconds,
        video.size_bytes as f64 / 1e6,
        path.display()
    );
    Ok(())
}

/// `hrl video` verbs.
#[derive(Debug, Subcommand)]
pub enum VideoCommand {
    /// List the videos recorded of explorations, navigations and batch runs.
    List {
        /// Only this agent's videos.
        #[arg(long)]
        agent: Option<String>,
        /// Only this exploration's videos.
        #[arg(long)]
        op: Option<String>,
        /// Only this batch's runs' videos.
        #[arg(long)]
        batch: Option<String>,
    },
    /// Download a video's MP4 (checked against its sha256).
    Download {
        /// Video id (vid-...).
        id: String,
        /// Write the MP4 here.
        #[arg(long)]
        out: PathBuf,
    },
    /// Delete a video.
    Delete {
        /// Video id (vid-...).
        id: String,
    },
}

/// Runs one `hrl video` verb.
pub async fn video_command(
    client: &Client,
    cmd: VideoCommand,
    as_json: bool,
) -> anyhow::Result<ExitCode> {
    match cmd {
        VideoCommand::List { agent, op, batch } => {
            let videos = client
                .list_videos(
                    agent.as_deref().unwrap_or(""),
                    op.as_deref().unwrap_or(""),
                    batch.as_deref().unwrap_or(""),
                )
                .await?;
            show(&List(&videos), as_json);
        }
        VideoCommand::Download { id, out } => {
            let v = client.download_video(&id, &out).await?;
            let text = format!("{} written to {}", v.id, out.display());
            show(&Line(text, json::video(&v)), as_json);
        }
        VideoCommand::Delete { id } => {
            client.delete_video(&id).await?;
            show(
                &Line(format!("deleted {id}"), json!({ "deleted": id })),
                as_json,
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}
