//! RenderEnvironment: the request checked against `limits.max_frame_*`, and a rendered frame
//! as PNG or raw RGB8.

use hrl_proto::v1 as pb;
use hrl_sim::{Camera, Frame, FrameRequest, MAX_COORD, Mark, Overlay};

use crate::bounds::Limits;
use crate::env_pool::FrameEvery;
use crate::error::ServerError;

/// Gymnasium's default frame side (MujocoEnv's width and height).
pub const DEFAULT_FRAME_SIDE: u32 = 480;

/// The frame to render for `req`, the format to send it in, and the marks to draw (its goal).
pub fn frame_request(
    req: &pb::RenderEnvironmentRequest,
    limits: &Limits,
) -> Result<(FrameRequest, pb::FrameFormat, Option<Overlay>), ServerError> {
    let (request, format) = checked(
        "",
        &req.camera,
        req.width,
        req.height,
        req.format,
        req.depth,
        limits,
    )?;
    let overlay = match req.goal.as_slice() {
        [] => None,
        &[x, y] if [x, y].iter().all(|v| v.is_finite() && v.abs() <= MAX_COORD) => Some(Overlay {
            points: vec![([x, y], Mark::Goal)],
            segments: Vec::new(),
        }),
        other => {
            return Err(ServerError::invalid(
                "goal",
                format!(
                    "must be empty or two finite numbers (x, y) within ±{MAX_COORD}, got {other:?}"
                ),
            ));
        }
    };
    Ok((request, format, overlay))
}

/// The frames a step call's `render` asks for (None: none), and their format.
pub fn frame_every(
    render: Option<&pb::RenderOptions>,
    limits: &Limits,
) -> Result<Option<(FrameEvery, pb::FrameFormat)>, ServerError> {
    let Some(r) = render.filter(|r| r.every > 0) else {
        return Ok(None);
    };
    let (request, format) = checked(
        "render.", &r.camera, r.width, r.height, r.format, false, limits,
    )?;
    Ok(Some((
        FrameEvery {
            request,
            every: u64::from(r.every),
        },
        format,
    )))
}

/// Refuses a batch whose frames could not fit one answer: at most a quarter of
/// `max_message_bytes` of raw pixels (PNG is smaller, but its size is not known beforehand).
pub fn check_frames_fit(
    frames: &FrameEvery,
    actions: usize,
    max_message_bytes: usize,
) -> Result<(), ServerError> {
    // Whatever the episode's step count, `actions` steps hit at most this many multiples.
    let count = (actions as u64).div_ceil(frames.every);
    let each = u64::from(frames.request.width) * u64::from(frames.request.height) * 3;
    let budget = max_message_bytes as u64 / 4;
    if count.saturating_mul(each) > budget {
        return Err(ServerError::LimitExceeded {
            message: format!(
                "this batch would render {count} frames of {} x {} ({} MB of pixels), above a \
                 quarter of server.max_message_bytes ({} MB); render every Nth step (render.every), \
                 smaller frames, or fewer actions per call",
                frames.request.width,
                frames.request.height,
                count.saturating_mul(each) / 1_000_000,
                budget / 1_000_000
            ),
        });
    }
    Ok(())
}

fn checked(
    prefix: &str,
    camera: &str,
    width: u32,
    height: u32,
    format: i32,
    depth: bool,
    limits: &Limits,
) -> Result<(FrameRequest, pb::FrameFormat), ServerError> {
    let format = pb::FrameFormat::try_from(format).map_err(|_| {
        ServerError::invalid(
            format!("{prefix}format"),
            format!(
                "unknown frame format {format}; use FRAME_FORMAT_PNG (0) or FRAME_FORMAT_RGB8 (1)"
            ),
        )
    })?;
    crate::bounds::check_camera(&format!("{prefix}camera"), camera)?;
    let side = |field: &str, v: u32, max: u32| {
        let v = if v == 0 {
            DEFAULT_FRAME_SIDE.min(max)
        } else {
            v
        };
        if v > max {
            return Err(ServerError::LimitExceeded {
                message: format!(
                    "{field} {v} is above the limit of {max} pixels (limits.max_frame_{field})"
                ),
            });
        }
        Ok(v)
    };
    let request = FrameRequest {
        camera: camera.parse().unwrap_or(Camera::Gymnasium),
        width: side("width", width, limits.max_frame_width)?,
        height: side("height", height, limits.max_frame_height)?,
        depth,
    };
    Ok((request, format))
}

/// The frames of a step batch in `format`.
pub fn frames(
    frames: Vec<(u64, Frame)>,
    render: Option<&(FrameEvery, pb::FrameFormat)>,
) -> Result<Vec<pb::Frame>, ServerError> {
    let Some((every, format)) = render else {
        return Ok(Vec::new());
    };
    frames
        .into_iter()
        .map(|(step, f)| frame(f, *format, &every.request.camera, step))
        .collect()
}

/// The frame in `format`, with `camera` and the episode's step count.
pub fn frame(
    f: Frame,
    format: pb::FrameFormat,
    camera: &Camera,
    episode_steps: u64,
) -> Result<pb::Frame, ServerError> {
    let data = match format {
        pb::FrameFormat::Png => f.png()?,
        pb::FrameFormat::Rgb8 => f.rgb,
    };
    let depth = f
        .depth
        .map(|d| d.iter().flat_map(|v| v.to_le_bytes()).collect())
        .unwrap_or_default();
    Ok(pb::Frame {
        width: f.width,
        height: f.height,
        format: format as i32,
        data,
        depth,
        camera: camera.to_string(),
        episode_steps,
    })
}
