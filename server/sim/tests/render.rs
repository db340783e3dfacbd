//! Frames: the `gymnasium` camera equals Gymnasium Ant-v5's own `render()` (fixtures made by
//! `fixtures/make_render_fixture.py` from Gymnasium itself), a `top` frame shows the maze's
//! walls where its map has them, and bad requests get clear errors.
//!
//! These need EGL (Mesa's software EGL on a machine without a GPU); `make test` installs it.

use std::path::PathBuf;

use hrl_sim::{AntEnv, Arena, Camera, EnvConfig, Frame, FrameRequest, MazeMap, Renderer, SimError};

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures")
}

fn read_png(path: &std::path::Path) -> anyhow::Result<(u32, u32, Vec<u8>)> {
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path)?));
    let mut reader = decoder.read_info()?;
    let mut buf = vec![0; reader.output_buffer_size().unwrap_or(0)];
    let info = reader.next_frame(&mut buf)?;
    anyhow::ensure!(
        info.color_type == png::ColorType::Rgb && info.bit_depth == png::BitDepth::Eight,
        "{} is not RGB8",
        path.display()
    );
    buf.truncate(info.buffer_size());
    Ok((info.width, info.height, buf))
}

/// Writes `frame` as `name` under `$HRL_RENDER_OUT`, when set, to look at.
fn keep(frame: &Frame, name: &str) -> anyhow::Result<()> {
    let Some(dir) = std::env::var_os("HRL_RENDER_OUT") else {
        return Ok(());
    };
    let file = std::fs::File::create(PathBuf::from(dir).join(name))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), frame.width, frame.height);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    enc.write_header()?.write_image_data(&frame.rgb)?;
    Ok(())
}

fn request(camera: Camera, width: u32, height: u32) -> FrameRequest {
    FrameRequest {
        camera,
        width,
        height,
        depth: false,
    }
}

#[test]
fn gymnasium_frames_equal_ant_v5_render() -> anyhow::Result<()> {
    let doc: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(
        fixtures().join("render_fixture.json"),
    )?)?;
    let floats = |v: &serde_json::Value| -> Vec<f64> {
        v.as_array()
            .map(|a| a.iter().filter_map(serde_json::Value::as_f64).collect())
            .unwrap_or_default()
    };
    let mut env = AntEnv::new(EnvConfig::default())?;
    env.reset_to(&floats(&doc["qpos0"]), &floats(&doc["qvel0"]))?;
    let actions: Vec<Vec<f64>> = doc["actions"]
        .as_array()
        .map(|a| a.iter().map(floats).collect())
        .unwrap_or_default();
    let mut renderer = Renderer::new();
    let frames = doc["frames"].as_array().map_or(&[][..], Vec::as_slice);
    assert_eq!(frames.len(), 2);
    let mut done = 0;
    for f in frames {
        let upto = f["after_steps"].as_u64().unwrap_or(0) as usize;
        for a in &actions[done..upto] {
            env.step(a)?;
        }
        done = upto;
        let (w, h, expected) = read_png(&fixtures().join(f["png"].as_str().unwrap_or("")))?;
        let frame = renderer.render(&mut env, &request(Camera::Gymnasium, w, h))?;
        assert_eq!((frame.width, frame.height), (w, h));
        keep(&frame, &format!("ours_{}", f["png"].as_str().unwrap_or("")))?;
        // Same MuJoCo, same model, same state, same GL implementation: the same pixels.
        let differing = frame
            .rgb
            .iter()
            .zip(&expected)
            .filter(|(a, b)| a != b)
            .count();
        assert_eq!(
            differing,
            0,
            "{differing} of {} bytes differ from Gymnasium's {}",
            expected.len(),
            f["png"]
        );
    }
    Ok(())
}

/// The cell (row, column) of `map` whose centre is at pixel (px, py) of a `top` frame.
fn pixel(frame: &Frame, px: u32, py: u32) -> [u8; 3] {
    let i = ((py * frame.width + px) * 3) as usize;
    [frame.rgb[i], frame.rgb[i + 1], frame.rgb[i + 2]]
}

#[test]
fn a_top_frame_shows_wall_where_the_map_has_walls() -> anyhow::Result<()> {
    let map = ["11111", "1r001", "10101", "100g1", "11111"];
    let scale = 2.0;
    let maze = MazeMap::parse(&map.map(str::to_owned), scale, 1.0)?;
    let mut env = AntEnv::new(EnvConfig {
        arena: Arena::Maze(maze.clone()),
        ..EnvConfig::default()
    })?;
    let size = 400;
    let frame = Renderer::new().render(&mut env, &request(Camera::Top, size, size))?;
    keep(&frame, "top_maze.png")?;
    // The frame spans the walls' extent plus a 1 m margin each side, centred on them.
    let (rows, cols) = (map.len(), map[0].len());
    let half = (cols.max(rows) as f64 * scale) / 2.0 + 1.0;
    let metres_per_px = 2.0 * half / f64::from(size);
    let mut walls = 0;
    for (r, row) in map.iter().enumerate() {
        for (c, cell) in row.chars().enumerate() {
            let [x, y] = maze.cell_center(r, c);
            // +x to the right, +y up; the arena is centred in the frame.
            let center = maze_center(&maze);
            let px = (f64::from(size) / 2.0 + (x - center[0]) / metres_per_px).round() as u32;
            let py = (f64::from(size) / 2.0 - (y - center[1]) / metres_per_px).round() as u32;
            let [red, green, blue] = pixel(&frame, px, py);
            if cell == 'r' {
                continue; // the ant stands there
            }
            let is_wall = cell == '1';
            // Walls are rgba 0.7 0.5 0.3 (brown, red well above blue); the floor is the
            // black and grey-green checker (red never well above blue). Lit from above, walls
            // come out pale yellow to brown.
            let looks_like_wall = i32::from(red) - i32::from(blue) > 40 && green > blue;
            assert_eq!(
                looks_like_wall,
                is_wall,
                "cell ({r}, {c}) {cell:?} at pixel ({px}, {py}) is {:?}",
                [red, green, blue]
            );
            walls += usize::from(is_wall);
        }
    }
    assert!(walls > 10);
    Ok(())
}

fn maze_center(maze: &MazeMap) -> [f64; 2] {
    let walls = maze.walls();
    let lo_x = walls
        .iter()
        .map(|w| w.center[0] - w.half_size[0])
        .fold(f64::INFINITY, f64::min);
    let hi_x = walls
        .iter()
        .map(|w| w.center[0] + w.half_size[0])
        .fold(f64::NEG_INFINITY, f64::max);
    let lo_y = walls
        .iter()
        .map(|w| w.center[1] - w.half_size[1])
        .fold(f64::INFINITY, f64::min);
    let hi_y = walls
        .iter()
        .map(|w| w.center[1] + w.half_size[1])
        .fold(f64::NEG_INFINITY, f64::max);
    [(lo_x + hi_x) / 2.0, (lo_y + hi_y) / 2.0]
}

#[test]
fn bad_sizes_and_unknown_cameras_are_refused_by_name() -> anyhow::Result<()> {
    let mut env = AntEnv::new(EnvConfig::default())?;
    let mut renderer = Renderer::new();
    for (w, h, field) in [(0, 10, "width"), (10, 0, "height"), (2000, 10, "width")] {
        let e = renderer
            .render(&mut env, &request(Camera::Track, w, h))
            .expect_err("bad size");
        assert!(
            matches!(&e, SimError::InvalidArgument { field: f, .. } if f == field),
            "{e}"
        );
    }
    let e = renderer
        .render(&mut env, &request("overhead".parse()?, 64, 64))
        .expect_err("unknown camera");
    let m = e.to_string();
    assert!(
        m.contains("overhead")
            && m.contains("gymnasium, track, top")
            && m.contains("track (the model's)"),
        "{m}"
    );
    // The renderer still works after refusals, at another size, with depth.
    let frame = renderer.render(
        &mut env,
        &FrameRequest {
            depth: true,
            ..request(Camera::Track, 64, 48)
        },
    )?;
    assert_eq!(frame.rgb.len(), 64 * 48 * 3);
    let depth = frame.depth.unwrap_or_default();
    assert_eq!(depth.len(), 64 * 48);
    assert!(depth.iter().all(|d| d.is_finite() && *d > 0.0));
    Ok(())
}
