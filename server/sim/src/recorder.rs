//! Videos of a walk, made beside it: [`VideoRecorder`] copies the ant's state every `stride`
//! steps into a queue; a thread of its own (with its own simulation of the same arena and its
//! own GL context) renders each state, and a third thread encodes the frames. The walk's own
//! environment is only read, so a recorded walk takes the same steps, to the bit, as one
//! without; if rendering falls behind, the queue fills and the walk waits for it.

use std::sync::Arc;
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;
use std::time::Instant;

use crate::{AntEnv, Camera, EnvConfig, FrameRequest, Mp4Encoder, Overlay, Renderer, SimError};
use crate::{Frame, VideoFormat};

/// States waiting to be rendered before the walk waits (about 250 KB of states).
const QUEUE: usize = 1024;
/// Frames waiting to be encoded before rendering waits (at 480×480, 700 KB each).
const FRAME_QUEUE: usize = 8;

/// What a video shows and how.
#[derive(Debug, Clone, PartialEq)]
pub struct VideoOptions {
    /// Where from.
    pub camera: Camera,
    /// Size and playback rate.
    pub format: VideoFormat,
    /// A frame every `stride` environment steps (1 or more); the first frame is the state
    /// before the first step.
    pub stride: u32,
    /// At most this many frames; later states are left out and the video says it was cut.
    pub max_frames: u64,
}

impl VideoOptions {
    /// Checks the format, the stride and the frame cap.
    pub fn validate(&self) -> Result<(), SimError> {
        self.format.validate()?;
        if self.stride == 0 {
            return Err(SimError::invalid(
                "stride",
                "must be at least 1 (a frame every `stride` environment steps)",
            ));
        }
        if self.max_frames == 0 {
            return Err(SimError::invalid("max_frames", "must be at least 1"));
        }
        Ok(())
    }

    /// Frames a walk of `steps` environment steps gives (the first state, then one every
    /// `stride` steps), before the cap.
    pub fn frames_for(&self, steps: u64) -> u64 {
        1 + steps / u64::from(self.stride.max(1))
    }
}

/// A finished video.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    /// The MP4 file.
    pub mp4: Vec<u8>,
    /// Frames in it.
    pub frames: u64,
    /// States left out by [`VideoOptions::max_frames`].
    pub frames_left_out: u64,
    /// Seconds spent rendering, and encoding (on their own threads, at the same time).
    pub render_secs: f64,
    /// Seconds spent encoding.
    pub encode_secs: f64,
}

impl Recording {
    /// Playback length in seconds.
    pub fn duration_secs(&self, fps: u32) -> f64 {
        self.frames as f64 / f64::from(fps.max(1))
    }
}

/// An encoder thread's MP4 and its seconds of work.
type Encoded = (Vec<u8>, f64);

/// One state to render.
struct Recorded {
    qpos: Vec<f64>,
    qvel: Vec<f64>,
    overlay: Option<Arc<Overlay>>,
}

/// Records a video of a walk (see the module docs). Dropping it without [`Self::finish`]
/// stops its threads and throws the video away.
pub struct VideoRecorder {
    options: VideoOptions,
    states: Option<SyncSender<Recorded>>,
    /// Frames rendered and the seconds it took.
    renderer: Option<JoinHandle<Result<(u64, f64), SimError>>>,
    /// The MP4 and the seconds it took.
    encoder: Option<JoinHandle<Result<Encoded, SimError>>>,
    steps: u64,
    queued: u64,
    left_out: u64,
    last_overlay: Option<Arc<Overlay>>,
}

impl std::fmt::Debug for VideoRecorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VideoRecorder")
            .field("options", &self.options)
            .field("steps", &self.steps)
            .field("queued", &self.queued)
            .finish_non_exhaustive()
    }
}

impl VideoRecorder {
    /// Starts recording `env` (its arena and current state, the first frame, drawn with
    /// `overlay`). Returns once that frame is rendered, so that a machine that cannot render
    /// says so before the walk begins.
    ///
    /// Errors: bad options (InvalidArgument), an unknown camera, no EGL ([`SimError::Render`]).
    pub fn start(
        env: &AntEnv,
        options: VideoOptions,
        overlay: Option<Overlay>,
    ) -> Result<Self, SimError> {
        options.validate()?;
        let (states, queue) = sync_channel::<Recorded>(QUEUE);
        let (frames, frame_queue) = sync_channel::<Frame>(FRAME_QUEUE);
        let (ready_tx, ready) = sync_channel::<Result<(), SimError>>(1);
        let format = options.format;
        let encoder = std::thread::Builder::new()
            .name("video-encode".to_owned())
            .spawn(move || encode(format, &frame_queue))
            .map_err(|e| SimError::Video(format!("starting the encoder thread: {e}")))?;
        let config = env.config().clone();
        let request = FrameRequest {
            camera: options.camera.clone(),
            width: format.width,
            height: format.height,
            depth: false,
        };
        let renderer = std::thread::Builder::new()
            .name("video-render".to_owned())
            .spawn(move || render(config, &request, &queue, &frames, &ready_tx))
            .map_err(|e| SimError::Video(format!("starting the render thread: {e}")))?;
        let mut this = Self {
            options,
            states: Some(states),
            renderer: Some(renderer),
            encoder: Some(encoder),
            steps: 0,
            queued: 0,
            left_out: 0,
            last_overlay: None,
        };
        this.queue(env, overlay);
        match ready.recv() {
            Ok(Ok(())) => Ok(this),
            Ok(Err(e)) => Err(e),
            Err(_) => Err(this.failure()),
        }
    }

    /// Call after every environment step of the walk: every `stride`-th step's state is
    /// queued, with the overlay `overlay` makes (called only then; an overlay equal to the
    /// last one is shared, not copied).
    pub fn step(&mut self, env: &AntEnv, overlay: impl FnOnce() -> Option<Overlay>) {
        self.steps += 1;
        if self.steps.is_multiple_of(u64::from(self.options.stride)) {
            self.queue(env, overlay());
        }
    }

    fn queue(&mut self, env: &AntEnv, overlay: Option<Overlay>) {
        if self.queued >= self.options.max_frames {
            self.left_out += 1;
            return;
        }
        let overlay = overlay.map(|o| match &self.last_overlay {
            Some(last) if **last == o => Arc::clone(last),
            _ => Arc::new(o),
        });
        self.last_overlay.clone_from(&overlay);
        let state = Recorded {
            qpos: env.qpos().to_vec(),
            qvel: env.qvel().to_vec(),
            overlay,
        };
        // A send fails only when the render thread has stopped on an error, which
        // `finish` reports.
        if let Some(tx) = &self.states
            && tx.send(state).is_ok()
        {
            self.queued += 1;
        }
    }

    /// Frames queued so far.
    pub fn frames(&self) -> u64 {
        self.queued
    }

    /// Waits for the last frames and returns the video.
    pub fn finish(mut self) -> Result<Recording, SimError> {
        let ((frames, render_secs), (mp4, encode_secs)) = self.join()?;
        Ok(Recording {
            mp4,
            frames,
            frames_left_out: self.left_out,
            render_secs,
            encode_secs,
        })
    }

    /// Closes the queue and waits for both threads. An encoder's error comes first: when the
    /// encoder stops, the renderer only knows that it did.
    #[allow(clippy::type_complexity)]
    fn join(&mut self) -> Result<((u64, f64), (Vec<u8>, f64)), SimError> {
        self.states = None;
        let rendered = join(self.renderer.take(), "render");
        let encoded = join(self.encoder.take(), "encode")?;
        Ok((rendered?, encoded))
    }

    /// The error that stopped the threads early.
    fn failure(&mut self) -> SimError {
        match self.join() {
            Err(e) => e,
            Ok(_) => SimError::Video("the video threads stopped".to_owned()),
        }
    }
}

impl Drop for VideoRecorder {
    fn drop(&mut self) {
        self.states = None;
        // The threads end once their queues close; nobody waits for them.
        self.renderer.take();
        self.encoder.take();
    }
}

fn join<T>(handle: Option<JoinHandle<Result<T, SimError>>>, what: &str) -> Result<T, SimError> {
    handle
        .ok_or_else(|| SimError::Video(format!("the {what} thread was already joined")))?
        .join()
        .map_err(|_| SimError::Video(format!("the video's {what} thread panicked")))?
}

/// The render thread: its own simulation of `config`'s arena, set to each state in turn.
fn render(
    config: EnvConfig,
    request: &FrameRequest,
    states: &Receiver<Recorded>,
    frames: &SyncSender<Frame>,
    ready: &SyncSender<Result<(), SimError>>,
) -> Result<(u64, f64), SimError> {
    let mut ready = Some(ready);
    let fail = |ready: &mut Option<&SyncSender<Result<(), SimError>>>, e: SimError| {
        if let Some(r) = ready.take() {
            let _ = r.send(Err(e.clone()));
        }
        e
    };
    let mut env = AntEnv::new(config).map_err(|e| fail(&mut ready, e))?;
    let mut renderer = Renderer::new();
    let (mut n, mut secs) = (0_u64, 0.0);
    for state in states {
        let t = Instant::now();
        env.reset_to(&state.qpos, &state.qvel)
            .and_then(|_| renderer.render_with(&mut env, request, state.overlay.as_deref()))
            .map_err(|e| fail(&mut ready, e))
            .and_then(|frame| {
                secs += t.elapsed().as_secs_f64();
                frames
                    .send(frame)
                    .map_err(|_| SimError::Video("the encoder stopped".to_owned()))
            })?;
        n += 1;
        if let Some(r) = ready.take() {
            let _ = r.send(Ok(()));
        }
    }
    Ok((n, secs))
}

/// The encode thread.
fn encode(format: VideoFormat, frames: &Receiver<Frame>) -> Result<Encoded, SimError> {
    let mut encoder = Mp4Encoder::new(format)?;
    let mut secs = 0.0;
    for frame in frames {
        let t = Instant::now();
        encoder.push(&frame)?;
        secs += t.elapsed().as_secs_f64();
    }
    Ok((encoder.finish()?, secs))
}
