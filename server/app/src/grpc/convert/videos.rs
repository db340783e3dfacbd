//! Videos: VideoOptions as the domain's [`VideoRequest`] (checked and completed by
//! [`VideoSpec::resolve`]), and recorded videos as `hrl.v1.Video`.

use hrl_proto::v1 as pb;

use crate::bounds::Limits;
use crate::error::ServerError;
use crate::grpc::convert::timestamp;
use crate::videos::{VideoRequest, VideoSpec, VideoView};

/// The video a request asks for (None: none), with the defaults filled in.
pub fn video_spec(
    options: Option<&pb::VideoOptions>,
    limits: &Limits,
) -> Result<Option<VideoSpec>, ServerError> {
    let Some(o) = options else {
        return Ok(None);
    };
    let request = VideoRequest {
        camera: o.camera.clone(),
        width: o.width,
        height: o.height,
        fps: o.fps,
        stride: o.stride,
        no_overlay: o.no_overlay,
    };
    VideoSpec::resolve(&request, limits, "video").map(Some)
}

/// A recorded video as the API shows it.
pub fn video(v: &VideoView) -> pb::Video {
    let m = &v.meta;
    pb::Video {
        id: v.record.id.clone(),
        agent_id: m.subject.agent_id.clone(),
        source: m.subject.source.clone(),
        batch_id: m.subject.batch_id.clone().unwrap_or_default(),
        run_index: m.subject.run_index.unwrap_or_default(),
        operation_id: v.record.operation_id.clone().unwrap_or_default(),
        camera: m.spec.camera.clone(),
        width: m.spec.width,
        height: m.spec.height,
        fps: m.spec.fps,
        stride: m.spec.stride,
        overlay: m.spec.overlay,
        frames: m.frames,
        frames_left_out: m.frames_left_out,
        duration_seconds: m.frames as f64 / f64::from(m.spec.fps.max(1)),
        env_steps: m.env_steps,
        size_bytes: v.record.digest.size,
        sha256: v
            .record
            .digest
            .files
            .first()
            .map(|f| f.sha256.clone())
            .unwrap_or_default(),
        create_time: Some(timestamp(v.record.created_ms)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_fill_in_and_bad_sizes_name_the_field() {
        let limits = Limits::default();
        let spec = video_spec(Some(&pb::VideoOptions::default()), &limits)
            .expect("the defaults are valid")
            .expect("a video was asked for");
        assert_eq!(
            (
                spec.camera.as_str(),
                spec.width,
                spec.height,
                spec.fps,
                spec.stride,
                spec.overlay
            ),
            ("top", 480, 480, 30, 2, true)
        );
        assert_eq!(video_spec(None, &limits).ok(), Some(None));
        let odd = pb::VideoOptions {
            width: 481,
            ..pb::VideoOptions::default()
        };
        let e = video_spec(Some(&odd), &limits)
            .expect_err("odd")
            .to_string();
        assert!(e.contains("video.width") && e.contains("even"), "{e}");
        let fast = pb::VideoOptions {
            fps: 61,
            ..pb::VideoOptions::default()
        };
        let e = video_spec(Some(&fast), &limits)
            .expect_err("fast")
            .to_string();
        assert!(e.contains("video.fps"), "{e}");
        let huge = pb::VideoOptions {
            width: 4096,
            ..pb::VideoOptions::default()
        };
        let e = video_spec(Some(&huge), &limits)
            .expect_err("huge")
            .to_string();
        assert!(e.contains("limits.max_frame_width"), "{e}");
    }
}
