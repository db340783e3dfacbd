//! RenderEnvironment: the request checked against `limits.max_frame_*`, and a rendered frame
//! as PNG or raw RGB8.

use hrl_proto::v1 as pb;
use hrl_sim::{Camera, Frame, FrameRequest};

use crate::bounds::Limits;
use crate::error::ServerError;

/// Gymnasium's default frame side (MujocoEnv's width and height).
pub const DEFAULT_FRAME_SIDE: u32 = 480;

/// Longest camera name accepted (MuJoCo names are short; this bounds the error message).
const MAX_CAMERA_NAME: usize = 128;

/// The frame to render for `req`, and the format to send it in.
pub fn frame_request(
    req: &pb::RenderEnvironmentRequest,
    limits: &Limits,
) -> Result<(FrameRequest, pb::FrameFormat), ServerError> {
    let format = pb::FrameFormat::try_from(req.format).map_err(|_| {
        ServerError::invalid(
            "format",
            format!(
                "unknown frame format {}; use FRAME_FORMAT_PNG (0) or FRAME_FORMAT_RGB8 (1)",
                req.format
            ),
        )
    })?;
    if req.camera.len() > MAX_CAMERA_NAME || req.camera.chars().any(char::is_control) {
        return Err(ServerError::invalid(
            "camera",
            format!(
                "must be a camera name of at most {MAX_CAMERA_NAME} printable bytes: \
                 gymnasium, track, top or one the model names"
            ),
        ));
    }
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
        camera: req.camera.parse().unwrap_or(Camera::Gymnasium),
        width: side("width", req.width, limits.max_frame_width)?,
        height: side("height", req.height, limits.max_frame_height)?,
        depth: req.depth,
    };
    Ok((request, format))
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
