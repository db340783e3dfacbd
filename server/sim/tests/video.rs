//! Videos: a recorded walk takes the same steps as one without, gives one frame per stride in
//! an MP4 of the asked size and length, and the overlay's marks show in `top` frames. (The
//! e2e tests decode a server's video with a real decoder, PyAV.)
//!
//! These need EGL (Mesa's software EGL on a machine without a GPU); `make test` installs it.

use std::io::Cursor;

use hrl_sim::{
    AntEnv, Arena, Camera, EnvConfig, FrameRequest, Mark, MazeMap, Overlay, Renderer, SimError,
    VideoFormat, VideoOptions, VideoRecorder,
};

fn options(camera: Camera, stride: u32) -> VideoOptions {
    VideoOptions {
        camera,
        format: VideoFormat {
            width: 160,
            height: 128,
            fps: 20,
        },
        stride,
        max_frames: 1000,
    }
}

/// A fixed, wobbly action sequence.
fn action(t: usize) -> Vec<f64> {
    (0..8)
        .map(|j| ((t * 7 + j * 3) as f64 * 0.37).sin())
        .collect()
}

#[test]
fn a_recorded_walk_takes_the_same_steps_and_gives_one_frame_per_stride() -> anyhow::Result<()> {
    let mut plain = AntEnv::new(EnvConfig::default())?;
    let mut filmed = AntEnv::new(EnvConfig::default())?;
    plain.reset();
    filmed.reset();
    let mut recorder = VideoRecorder::start(&filmed, options(Camera::Track, 4), None)?;
    let steps = 201;
    for t in 0..steps {
        plain.step(&action(t))?;
        filmed.step(&action(t))?;
        recorder.step(&filmed, || None);
        let same = plain
            .qpos()
            .iter()
            .chain(plain.qvel())
            .zip(filmed.qpos().iter().chain(filmed.qvel()))
            .all(|(a, b)| a.to_bits() == b.to_bits());
        assert!(same, "the recorded walk left the plain one at step {t}");
    }
    let video = recorder.finish()?;
    let frames = 1 + steps as u64 / 4;
    assert_eq!(video.frames, frames);
    assert_eq!(video.frames_left_out, 0);
    let len = video.mp4.len() as u64;
    let mp4 = mp4::Mp4Reader::read_header(Cursor::new(video.mp4), len)?;
    let track = mp4.tracks().values().next().expect("a video track");
    assert_eq!(u64::from(track.sample_count()), frames);
    assert_eq!((track.width(), track.height()), (160, 128));
    assert_eq!(track.duration().as_millis(), u128::from(frames) * 1000 / 20);
    Ok(())
}

#[test]
fn frames_beyond_the_cap_are_left_out_and_counted() -> anyhow::Result<()> {
    let mut env = AntEnv::new(EnvConfig::default())?;
    env.reset();
    let mut opts = options(Camera::Track, 1);
    opts.max_frames = 5;
    let mut recorder = VideoRecorder::start(&env, opts, None)?;
    for t in 0..9 {
        env.step(&action(t))?;
        recorder.step(&env, || None);
    }
    let video = recorder.finish()?;
    assert_eq!((video.frames, video.frames_left_out), (5, 5));
    Ok(())
}

#[test]
fn bad_options_and_unknown_cameras_fail_before_the_walk() -> anyhow::Result<()> {
    let env = AntEnv::new(EnvConfig::default())?;
    let mut odd = options(Camera::Top, 1);
    odd.format.width = 161;
    let e = VideoRecorder::start(&env, odd, None).expect_err("an odd width");
    assert!(
        matches!(&e, SimError::InvalidArgument { field, .. } if field == "width"),
        "{e}"
    );
    let e = VideoRecorder::start(&env, options(Camera::Top, 0), None).expect_err("stride 0");
    assert!(
        matches!(&e, SimError::InvalidArgument { field, .. } if field == "stride"),
        "{e}"
    );
    let e = VideoRecorder::start(&env, options(Camera::Named("nope".into()), 1), None)
        .expect_err("an unknown camera");
    assert!(e.to_string().contains("no camera \"nope\""), "{e}");
    Ok(())
}

#[test]
fn overlay_marks_show_in_a_top_frame() -> anyhow::Result<()> {
    let map = ["11111", "1r001", "10101", "100g1", "11111"];
    let maze = MazeMap::parse(&map.map(str::to_owned), 2.0, 1.0)?;
    let goal = maze.cell_center(3, 3);
    let mut env = AntEnv::new(EnvConfig {
        arena: Arena::Maze(maze.clone()),
        ..EnvConfig::default()
    })?;
    let request = FrameRequest {
        camera: Camera::Top,
        width: 200,
        height: 200,
        depth: false,
    };
    let overlay = Overlay {
        points: vec![(goal, Mark::Goal)],
        segments: vec![(maze.cell_center(1, 3), maze.cell_center(3, 3), Mark::Path)],
    };
    let mut renderer = Renderer::new();
    let without = renderer.render(&mut env, &request)?;
    let with = renderer.render_with(&mut env, &request, Some(&overlay))?;
    // The 5×5 maze of 2 m cells spans 10 m, plus 1 m each side: 12 m over 200 px, centred.
    let to_px = |p: [f64; 2]| {
        let centre = maze.cell_center(2, 2);
        let s = 200.0 / 12.0;
        let px = (100.0 + (p[0] - centre[0]) * s).round() as u32;
        let py = (100.0 - (p[1] - centre[1]) * s).round() as u32;
        ((py * 200 + px) * 3) as usize
    };
    let magenta = |rgb: &[u8]| rgb[0] > 150 && rgb[2] > 150 && rgb[1] < 100;
    let yellow = |rgb: &[u8]| rgb[0] > 150 && rgb[1] > 150 && rgb[2] < 100;
    let g = to_px(goal);
    assert!(
        magenta(&with.rgb[g..g + 3]),
        "goal pixel {:?}",
        &with.rgb[g..g + 3]
    );
    assert!(!magenta(&without.rgb[g..g + 3]));
    let mid = maze.cell_center(2, 3);
    let m = to_px(mid);
    assert!(
        yellow(&with.rgb[m..m + 3]),
        "path pixel {:?}",
        &with.rgb[m..m + 3]
    );
    assert!(!yellow(&without.rgb[m..m + 3]));
    if let Some(dir) = std::env::var_os("HRL_RENDER_OUT") {
        std::fs::write(std::path::Path::new(&dir).join("overlay.png"), with.png()?)?;
    }
    Ok(())
}
