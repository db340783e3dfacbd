//! Frames of an [`AntEnv`]: MuJoCo's own renderer (mjv/mjr through mujoco-rs) on an offscreen
//! EGL context. Headless: on a machine without a GPU, Mesa's software EGL device renders.
//!
//! A [`Renderer`] holds the GL context and is made on the thread that renders, at its first
//! frame (an environment that never renders pays nothing); it stays on that thread.

use std::fmt;
use std::str::FromStr;

use mujoco_rs::prelude::{MjtCamera, MjtObjBase, MjvCamera};
use mujoco_rs::renderer::{MjRenderer, RendererError};

use crate::{AntEnv, SimError};

/// Largest frame width and height (the model's offscreen buffer, `visual/global` in
/// `assets/ant.xml`).
pub const MAX_FRAME_SIDE: u32 = 1024;

/// Where a frame is seen from.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum Camera {
    /// The camera Gymnasium Ant-v5's `render()` uses, so that frames compare with Ant-v5's: a
    /// free camera 4 m from the median of the geoms' positions at the renderer's first
    /// `gymnasium` frame (azimuth 90°, elevation -45°), which stays where it was put, as
    /// Gymnasium's viewer does for the life of an environment.
    Gymnasium,
    /// Follows the torso from behind and above, far enough to see the legs' gait.
    Track,
    /// The whole arena from straight above (+x right, +y up), walls visible.
    Top,
    /// A camera the model names.
    Named(String),
}

impl Camera {
    /// The names of the built-in cameras.
    pub const BUILT_IN: [&'static str; 3] = ["gymnasium", "track", "top"];
}

impl FromStr for Camera {
    type Err = std::convert::Infallible;

    /// `gymnasium`, `track`, `top` (and the empty string, `gymnasium`); any other name is a
    /// camera of the model, checked when a frame is rendered.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Ok(match s {
            "" | "gymnasium" => Self::Gymnasium,
            "track" => Self::Track,
            "top" => Self::Top,
            other => Self::Named(other.to_owned()),
        })
    }
}

impl fmt::Display for Camera {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Gymnasium => f.write_str("gymnasium"),
            Self::Track => f.write_str("track"),
            Self::Top => f.write_str("top"),
            Self::Named(n) => f.write_str(n),
        }
    }
}

/// What to render.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FrameRequest {
    /// Where from.
    pub camera: Camera,
    /// Width in pixels, 1 to [`MAX_FRAME_SIDE`].
    pub width: u32,
    /// Height in pixels, 1 to [`MAX_FRAME_SIDE`].
    pub height: u32,
    /// Also read the depth buffer.
    pub depth: bool,
}

impl FrameRequest {
    /// Checks the size; the message names the field.
    pub fn validate(&self) -> Result<(), SimError> {
        for (field, v) in [("width", self.width), ("height", self.height)] {
            if v == 0 || v > MAX_FRAME_SIDE {
                return Err(SimError::invalid(
                    field,
                    format!("must be 1 to {MAX_FRAME_SIDE} pixels, got {v}"),
                ));
            }
        }
        Ok(())
    }
}

/// One rendered frame, rows top to bottom.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `height * width * 3` bytes, RGB8, row-major (Gymnasium's `render()` layout).
    pub rgb: Vec<u8>,
    /// `height * width` distances from the camera in metres, when asked for.
    pub depth: Option<Vec<f32>>,
}

impl Frame {
    /// The RGB as a PNG file (fast compression: frames are sent, not archived).
    pub fn png(&self) -> Result<Vec<u8>, SimError> {
        use mujoco_rs::renderer::png;
        let mut out = Vec::with_capacity(self.rgb.len() / 4);
        let mut enc = png::Encoder::new(&mut out, self.width, self.height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        enc.set_compression(png::Compression::Fast);
        enc.write_header()
            .and_then(|mut w| w.write_image_data(&self.rgb))
            .map_err(|e| SimError::Render(format!("encoding the PNG: {e}")))?;
        Ok(out)
    }
}

/// The text naming the packages a machine without EGL lacks.
pub const EGL_PACKAGES: &str = "libegl1, libegl-mesa0 and libgl1-mesa-dri (Debian/Ubuntu; Mesa's \
                                software EGL, or a GPU driver's EGL)";

/// A GL context and scene for one size, rebuilt when the size or depth changes.
pub struct Renderer {
    inner: Option<(MjRenderer, u32, u32, bool)>,
    /// Where the `gymnasium` camera looks, fixed at its first frame.
    gymnasium_lookat: Option<[f64; 3]>,
}

impl fmt::Debug for Renderer {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Renderer")
            .field("size", &self.inner.as_ref().map(|(_, w, h, d)| (w, h, d)))
            .finish_non_exhaustive()
    }
}

impl Default for Renderer {
    fn default() -> Self {
        Self::new()
    }
}

/// Distance of the `track` camera from the torso, metres.
const TRACK_DISTANCE: f64 = 6.0;
/// Elevation of the `track` camera, degrees (negative: looking down).
const TRACK_ELEVATION: f64 = -35.0;
/// Half the side of the square a `top` frame of the free arena shows, metres.
const FREE_TOP_HALF: f64 = 8.0;
/// Margin around the arena's walls in a `top` frame, metres.
const TOP_MARGIN: f64 = 1.0;

impl Renderer {
    /// A renderer with no GL context yet (made at the first frame).
    pub fn new() -> Self {
        Self {
            inner: None,
            gymnasium_lookat: None,
        }
    }

    /// Renders `env`'s current state.
    ///
    /// Errors: a bad size or an unknown camera (InvalidArgument), and no EGL on this machine
    /// ([`SimError::Render`], naming the packages to install).
    pub fn render(&mut self, env: &mut AntEnv, request: &FrameRequest) -> Result<Frame, SimError> {
        request.validate()?;
        if request.camera == Camera::Gymnasium && self.gymnasium_lookat.is_none() {
            self.gymnasium_lookat = Some(median_geom_position(env));
        }
        let camera = camera_for(env, &request.camera, self.gymnasium_lookat)?;
        let (w, h, d) = (request.width, request.height, request.depth);
        if !matches!(&self.inner, Some((_, iw, ih, id)) if (*iw, *ih, *id) == (w, h, d)) {
            // Drop the old context first: a machine has few of them to spare.
            self.inner = None;
            let r = MjRenderer::builder()
                .width(w)
                .height(h)
                .rgb(true)
                .depth(d)
                .num_visual_user_geom(0)
                .build(env.model())
                .map_err(render_error)?;
            self.inner = Some((r, w, h, d));
        }
        let Some((r, ..)) = self.inner.as_mut() else {
            return Err(SimError::Render("the renderer was not created".into()));
        };
        r.set_camera(camera);
        r.sync_data(env.data_mut()).map_err(render_error)?;
        r.render().map_err(render_error)?;
        let rgb = r
            .rgb_flat()
            .ok_or_else(|| SimError::Render("RGB rendering is off".into()))?
            .to_vec();
        let depth = if d {
            r.depth_flat().map(<[f32]>::to_vec)
        } else {
            None
        };
        Ok(Frame {
            width: w,
            height: h,
            rgb,
            depth,
        })
    }
}

fn render_error(e: RendererError) -> SimError {
    match e {
        RendererError::GlutinError(g) => SimError::Render(format!(
            "no OpenGL context could be made on any EGL device ({g}); install {EGL_PACKAGES}"
        )),
        other => SimError::Render(other.to_string()),
    }
}

/// Distance of the `gymnasium` camera (Ant-v5's `default_camera_config`).
const GYMNASIUM_DISTANCE: f64 = 4.0;

/// The per-axis median of the geoms' positions (numpy's median: the mean of the two middle
/// values of an even count), where Gymnasium's offscreen viewer points its camera.
fn median_geom_position(env: &AntEnv) -> [f64; 3] {
    let xpos = env.geom_positions();
    let mut out = [0.0; 3];
    for (k, o) in out.iter_mut().enumerate() {
        let mut v: Vec<f64> = xpos.iter().map(|p| p[k]).collect();
        v.sort_by(f64::total_cmp);
        let n = v.len();
        *o = match n {
            0 => 0.0,
            _ if n % 2 == 1 => v[n / 2],
            _ => (v[n / 2 - 1] + v[n / 2]) / 2.0,
        };
    }
    out
}

/// The mjvCamera of `camera` for `env`'s model and arena.
fn camera_for(
    env: &AntEnv,
    camera: &Camera,
    gymnasium_lookat: Option<[f64; 3]>,
) -> Result<MjvCamera, SimError> {
    let model = env.model();
    let named = |name: &str| model.name_to_id(MjtObjBase::mjOBJ_CAMERA, name);
    Ok(match camera {
        Camera::Gymnasium => {
            // mujoco.MjvCamera()'s defaults (mjv_defaultCamera), then Gymnasium's settings.
            let mut c = MjvCamera::new_user();
            c.type_ = MjtCamera::mjCAMERA_FREE as i32;
            c.fixedcamid = -1;
            c.trackbodyid = -1;
            c.lookat = gymnasium_lookat.unwrap_or_default();
            c.distance = GYMNASIUM_DISTANCE;
            c.azimuth = 90.0;
            c.elevation = -45.0;
            c.orthographic = 0;
            c
        }
        Camera::Track => {
            let mut c = MjvCamera::new_tracking(1);
            c.distance = TRACK_DISTANCE;
            c.elevation = TRACK_ELEVATION;
            c.azimuth = 90.0;
            c
        }
        Camera::Top => {
            let walls = env.config().arena.walls();
            let (center, half) = if walls.is_empty() {
                let q = env.qpos();
                ([q[0], q[1]], FREE_TOP_HALF)
            } else {
                let mut lo = [f64::INFINITY; 2];
                let mut hi = [f64::NEG_INFINITY; 2];
                for w in &walls {
                    for k in 0..2 {
                        lo[k] = lo[k].min(w.center[k] - w.half_size[k]);
                        hi[k] = hi[k].max(w.center[k] + w.half_size[k]);
                    }
                }
                let half = ((hi[0] - lo[0]).max(hi[1] - lo[1])) / 2.0 + TOP_MARGIN;
                ([(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0], half)
            };
            let fovy = f64::from(model.vis().global.fovy).to_radians();
            let mut c = MjvCamera::new_user();
            c.type_ = MjtCamera::mjCAMERA_FREE as i32;
            c.lookat = [center[0], center[1], 0.0];
            c.distance = half / (fovy / 2.0).tan();
            c.elevation = -90.0;
            c.azimuth = 90.0;
            c
        }
        Camera::Named(name) => {
            let id = (!name.contains('\0')).then(|| named(name)).flatten();
            MjvCamera::new_fixed(id.ok_or_else(|| {
                let mut known: Vec<String> =
                    Camera::BUILT_IN.iter().map(|s| (*s).to_owned()).collect();
                known.extend(
                    (0..model.ffi().ncam as usize)
                        .filter_map(|i| model.id_to_name(MjtObjBase::mjOBJ_CAMERA, i))
                        .map(|n| format!("{n} (the model's)")),
                );
                SimError::invalid(
                    "camera",
                    format!("no camera {name:?}; cameras: {}", known.join(", ")),
                )
            })?)
        }
    })
}
