//! Recorded videos (MP4, H.264) of explorations, navigations and batch runs, kept as
//! artefacts (`videos/<id>.mp4`, sha256 in SQLite) to list, download and delete. What a
//! request asks for is a [`VideoRequest`]; [`VideoSpec`] is it with the defaults filled in.

use std::sync::Arc;

use hrl_sim::{Camera, Recording, VideoFormat, VideoOptions};
use serde::{Deserialize, Serialize};

use crate::bounds::{Limits, check_camera};
use crate::error::ServerError;
use crate::operation::now_ms;
use crate::store::{
    ArtefactKind, ArtefactRecord, ArtefactState, ArtefactStorage, Store, video_key,
};

/// Prefix of video ids.
pub const VIDEO_ID_PREFIX: &str = "vid-";

/// Frame side when a request says 0 (clamped to the limit).
pub const DEFAULT_VIDEO_SIDE: u32 = 480;

/// A video as a request gives it: 0 and "" mean the default.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VideoRequest {
    /// `top` (default), `track`, `gymnasium` or a camera the model names.
    pub camera: String,
    /// Pixels, even; 0: 480 (or the limit, if smaller).
    pub width: u32,
    /// Pixels, even; 0: 480 (or the limit, if smaller).
    pub height: u32,
    /// Playback frames per second; 0: 30.
    pub fps: u32,
    /// A frame every `stride` environment steps; 0: 2.
    pub stride: u32,
    /// Leave out the agent's graph and plan.
    pub no_overlay: bool,
}

/// A video with the defaults filled in (stored in an exploration's spec, so that a restarted
/// exploration records the rest of it).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VideoSpec {
    /// Camera name (`top`, `track`, `gymnasium` or the model's).
    pub camera: String,
    /// Pixels (even).
    pub width: u32,
    /// Pixels (even).
    pub height: u32,
    /// Playback frames per second.
    pub fps: u32,
    /// A frame every `stride` environment steps.
    pub stride: u32,
    /// Draw the agent's graph and plan into the frames.
    pub overlay: bool,
}

impl VideoSpec {
    /// Playback rate when a request says 0.
    pub const DEFAULT_FPS: u32 = 30;
    /// Stride when a request says 0.
    pub const DEFAULT_STRIDE: u32 = 2;
    /// Camera when a request names none.
    pub const DEFAULT_CAMERA: &'static str = "top";

    /// `request` with its defaults, checked against `limits.max_frame_*` and the encoder's
    /// bounds; errors name `field.<part>`. (Whether the model has a named camera is known when
    /// the first frame is rendered.)
    pub fn resolve(
        request: &VideoRequest,
        limits: &Limits,
        field: &str,
    ) -> Result<Self, ServerError> {
        let r = request;
        check_camera(&format!("{field}.camera"), &r.camera)?;
        let side = |part: &str, v: u32, max: u32| {
            let v = if v == 0 {
                DEFAULT_VIDEO_SIDE.min(max)
            } else {
                v
            };
            if v > max {
                return Err(ServerError::LimitExceeded {
                    message: format!(
                        "{field}.{part} {v} is above the limit of {max} pixels \
                         (limits.max_frame_{part})"
                    ),
                });
            }
            Ok(v)
        };
        let or = |v: u32, default: u32| if v == 0 { default } else { v };
        let spec = Self {
            camera: if r.camera.is_empty() {
                Self::DEFAULT_CAMERA.to_owned()
            } else {
                r.camera.clone()
            },
            width: side("width", r.width, limits.max_frame_width)?,
            height: side("height", r.height, limits.max_frame_height)?,
            fps: or(r.fps, Self::DEFAULT_FPS),
            stride: or(r.stride, Self::DEFAULT_STRIDE),
            overlay: !r.no_overlay,
        };
        spec.format().validate().map_err(|e| match e {
            hrl_sim::SimError::InvalidArgument { field: f, reason } => {
                ServerError::invalid(format!("{field}.{f}"), reason)
            }
            other => ServerError::Sim(other),
        })?;
        Ok(spec)
    }

    fn format(&self) -> VideoFormat {
        VideoFormat {
            width: self.width,
            height: self.height,
            fps: self.fps,
        }
    }

    /// The recorder's options, with at most `max_frames` frames.
    pub fn options(&self, max_frames: u64) -> VideoOptions {
        VideoOptions {
            camera: self.camera.parse().unwrap_or(Camera::Top),
            format: self.format(),
            stride: self.stride,
            max_frames,
        }
    }
}

/// What a video is of.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct VideoSubject {
    /// The agent filmed ("" for a batch run).
    #[serde(default)]
    pub agent_id: String,
    /// "explore", "navigate" or "run".
    pub source: String,
    /// The batch of a batch run.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub batch_id: Option<String>,
    /// The run's index in its batch.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub run_index: Option<u32>,
}

impl VideoSubject {
    /// An agent's exploration or navigation (`source`).
    pub fn of_agent(agent: &str, source: &str) -> Self {
        Self {
            agent_id: agent.to_owned(),
            source: source.to_owned(),
            ..Self::default()
        }
    }
}

/// What a video's record holds beside its digest (the artefact's `meta`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VideoMeta {
    /// What it is of.
    #[serde(flatten)]
    pub subject: VideoSubject,
    /// What was asked for.
    pub spec: VideoSpec,
    /// Frames in the file.
    pub frames: u64,
    /// States left out at the frame cap.
    pub frames_left_out: u64,
    /// Environment steps the video covers.
    pub env_steps: u64,
    /// Seconds spent rendering (on a thread of its own).
    pub render_secs: f64,
    /// Seconds spent encoding (on a thread of its own).
    pub encode_secs: f64,
}

/// A recorded video: its artefact record and what it shows.
#[derive(Debug, Clone, PartialEq)]
pub struct VideoView {
    /// The artefact (id, key, digest, creation time, operation).
    pub record: ArtefactRecord,
    /// What it shows.
    pub meta: VideoMeta,
}

impl VideoView {
    fn from_record(record: ArtefactRecord) -> Result<Self, ServerError> {
        let meta = serde_json::from_value(record.meta.clone()).map_err(|e| {
            ServerError::Store(format!("video {}: its recorded meta: {e}", record.id))
        })?;
        Ok(Self { record, meta })
    }
}

/// Which videos a listing returns (every field that is set must match).
#[derive(Debug, Clone, Copy, Default)]
pub struct VideoFilter<'a> {
    /// Of this agent.
    pub agent: Option<&'a str>,
    /// Of this exploration.
    pub operation: Option<&'a str>,
    /// Of this batch's runs.
    pub batch: Option<&'a str>,
}

/// The videos' records and files.
pub struct Videos {
    store: Arc<Store>,
    storage: Arc<dyn ArtefactStorage>,
    max_frames: u64,
}

impl std::fmt::Debug for Videos {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Videos")
            .field("max_frames", &self.max_frames)
            .finish_non_exhaustive()
    }
}

impl Videos {
    /// Videos kept in `storage`, recorded in `store`, of at most `max_frames` frames each.
    pub fn new(store: Arc<Store>, storage: Arc<dyn ArtefactStorage>, max_frames: u64) -> Self {
        Self {
            store,
            storage,
            max_frames,
        }
    }

    /// Most frames of one video (`agents.max_video_frames`).
    pub fn max_frames(&self) -> u64 {
        self.max_frames
    }

    /// Checks that a walk of `steps` steps fits the frame cap with `spec`'s stride; the
    /// message says which stride would.
    pub fn check_frames(&self, spec: &VideoSpec, steps: u64) -> Result<(), ServerError> {
        let max = self.max_frames;
        let frames = 1 + steps / u64::from(spec.stride.max(1));
        if frames > max {
            let stride = steps.div_ceil(max.saturating_sub(1).max(1));
            return Err(ServerError::invalid(
                "video.stride",
                format!(
                    "a frame every {} of {steps} steps makes {frames} frames, more than \
                     agents.max_video_frames ({max}); ask for a stride of at least {stride}",
                    spec.stride
                ),
            ));
        }
        Ok(())
    }

    /// Keeps a finished recording (`operation`: the exploration that made it). Blocking.
    pub fn save(
        &self,
        subject: VideoSubject,
        operation: Option<&str>,
        (spec, recording): (VideoSpec, Recording),
        env_steps: u64,
    ) -> Result<VideoView, ServerError> {
        let id = format!(
            "{VIDEO_ID_PREFIX}{}",
            &uuid::Uuid::new_v4().simple().to_string()[..12]
        );
        let key = video_key(&id);
        let digest = self.storage.put_file(&key, &recording.mp4)?;
        let meta = VideoMeta {
            subject,
            spec,
            frames: recording.frames,
            frames_left_out: recording.frames_left_out,
            env_steps,
            render_secs: recording.render_secs,
            encode_secs: recording.encode_secs,
        };
        let record = ArtefactRecord {
            id,
            kind: ArtefactKind::Video,
            path: key,
            digest,
            meta: serde_json::to_value(&meta)
                .map_err(|e| ServerError::Store(format!("a video's meta: {e}")))?,
            state: ArtefactState::Ok,
            state_reason: String::new(),
            created_ms: now_ms(),
            operation_id: operation.map(str::to_owned),
        };
        self.store.put_artefact(&record)?;
        tracing::info!(
            video = %record.id,
            frames = meta.frames,
            bytes = record.digest.size,
            render_secs = meta.render_secs,
            encode_secs = meta.encode_secs,
            "video saved"
        );
        Ok(VideoView { record, meta })
    }

    /// Videos that match `filter`, oldest first. Blocking (SQLite).
    pub fn list(&self, filter: VideoFilter<'_>) -> Result<Vec<VideoView>, ServerError> {
        let matches = |v: &VideoView| {
            let s = &v.meta.subject;
            filter.agent.is_none_or(|a| s.agent_id == a)
                && filter
                    .operation
                    .is_none_or(|op| v.record.operation_id.as_deref() == Some(op))
                && filter
                    .batch
                    .is_none_or(|b| s.batch_id.as_deref() == Some(b))
        };
        let mut out = Vec::new();
        for record in self.store.list_artefacts(Some(ArtefactKind::Video))? {
            let view = VideoView::from_record(record)?;
            if matches(&view) {
                out.push(view);
            }
        }
        Ok(out)
    }

    /// Video `id`'s record (VideoNotFound if none). Blocking (SQLite).
    pub fn get(&self, id: &str) -> Result<VideoView, ServerError> {
        let record = self
            .store
            .get_artefact(id)?
            .filter(|a| a.kind == ArtefactKind::Video)
            .ok_or_else(|| ServerError::VideoNotFound { id: id.to_owned() })?;
        VideoView::from_record(record)
    }

    /// A video and its MP4, checked against the recorded sha256 (a changed file is
    /// quarantined and DATA_LOSS). Blocking (reads the file).
    pub fn file(&self, id: &str) -> Result<(VideoView, Vec<u8>), ServerError> {
        let view = self.get(id)?;
        if view.record.state != ArtefactState::Ok {
            return Err(ServerError::precondition(format!(
                "video '{id}' is {} ({}); delete it",
                view.record.state.as_str(),
                view.record.state_reason
            )));
        }
        let path = self.storage.local_path(&view.record.path)?;
        let bytes = std::fs::read(&path)
            .map_err(|e| ServerError::io(format!("reading video {}", path.display()), e))?;
        let sha = crate::store::artefacts::sha256_hex(&bytes);
        let expected = view
            .record
            .digest
            .files
            .first()
            .map(|f| f.sha256.as_str())
            .unwrap_or_default();
        if sha != expected {
            let why = format!("its sha256 is {sha}, {expected} was recorded");
            let moved = self.storage.quarantine(&view.record.path, &why)?;
            let reason = format!("checksum verification failed ({why}); moved to {moved:?}");
            self.store
                .set_artefact_state(id, ArtefactState::Quarantined, &reason)?;
            return Err(ServerError::DataLoss {
                message: format!("video '{id}': {reason}"),
            });
        }
        Ok((view, bytes))
    }

    /// Deletes a video's file and record. Blocking.
    pub fn delete(&self, id: &str) -> Result<(), ServerError> {
        let view = self.get(id)?;
        self.storage.delete(&view.record.path)?;
        self.store.delete_artefact(id)?;
        Ok(())
    }

    /// Deletes every video that matches `filter` (with its agent or batch); returns how many.
    /// Blocking.
    pub fn delete_all(&self, filter: VideoFilter<'_>) -> Result<usize, ServerError> {
        let videos = self.list(filter)?;
        for v in &videos {
            self.delete(&v.record.id)?;
        }
        Ok(videos.len())
    }
}
