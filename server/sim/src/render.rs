//! Frames of an [`AntEnv`]: MuJoCo's own renderer (mjv_updateScene, mjr_render) into its
//! offscreen buffer, on an EGL context of our own (glutin). Headless: on a machine without a
//! GPU, Mesa's software EGL device (llvmpipe) renders; where a GPU's EGL device is listed
//! first, it is the one used.
//!
//! A [`Renderer`] makes its GL context at its first frame, on the thread that renders (an
//! environment that never renders pays nothing), and must stay on that thread.

use std::fmt;
use std::num::NonZero;
use std::str::FromStr;

use glutin::api::egl::context::PossiblyCurrentContext;
use glutin::api::egl::device::Device;
use glutin::api::egl::display::Display;
use glutin::api::egl::surface::Surface;
use glutin::config::{ConfigSurfaceTypes, ConfigTemplateBuilder};
use glutin::context::{ContextApi, ContextAttributesBuilder, GlProfile, Version};
use glutin::prelude::{GlDisplay as _, NotCurrentGlContext as _, PossiblyCurrentGlContext as _};
use glutin::surface::{PbufferSurface, SurfaceAttributesBuilder};
use mujoco_rs::prelude::{
    MjrContext, MjrRectangle, MjtCamera, MjtObjBase, MjtRndFlag, MjvCamera, MjvOption, MjvPerturb,
    MjvScene,
};

use crate::{AntEnv, Overlay, SimError};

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

/// An EGL context (current on its thread) and MuJoCo's scene and rendering context for one
/// model. Frames of any size up to the model's offscreen buffer share them.
struct Gl {
    // Field order is drop order: MuJoCo's context goes while the GL context is still there.
    scene: MjvScene,
    /// Geoms the model's own scene needs (the scene holds these plus an overlay's).
    base_geoms: usize,
    context: MjrContext,
    surface: Surface<PbufferSurface>,
    gl: PossiblyCurrentContext,
}

impl Gl {
    /// A context on the first EGL device that gives one, for `env`'s model.
    fn new(env: &AntEnv) -> Result<Self, SimError> {
        let no_egl = |why: String| {
            SimError::Render(format!(
                "no OpenGL context could be made on any EGL device ({why}); install {EGL_PACKAGES}"
            ))
        };
        let devices = Device::query_devices().map_err(|e| no_egl(e.to_string()))?;
        let mut last = "no EGL device is listed".to_owned();
        for device in devices {
            match Self::on_device(&device) {
                Ok((gl, surface)) => {
                    // SAFETY: the GL context just made is current on this thread, where this
                    // `Gl` stays (the renderer is not Send); `scene` and `context` are dropped
                    // before it (field order).
                    #[allow(unsafe_code)]
                    let mut context = unsafe { MjrContext::new(env.model()) };
                    context.offscreen();
                    let base_geoms = env.model().ffi().ngeom as usize + 100;
                    let scene = MjvScene::new(env.model(), base_geoms);
                    tracing::debug!(
                        device = device.name().unwrap_or("unnamed"),
                        "EGL context made"
                    );
                    return Ok(Self {
                        scene,
                        base_geoms,
                        context,
                        surface,
                        gl,
                    });
                }
                Err(e) => last = e.to_string(),
            }
        }
        Err(no_egl(last))
    }

    fn on_device(
        device: &Device,
    ) -> glutin::error::Result<(PossiblyCurrentContext, Surface<PbufferSurface>)> {
        // SAFETY: `device` came from EGL's own device list.
        #[allow(unsafe_code)]
        let display = unsafe { Display::with_device(device, None)? };
        let template = ConfigTemplateBuilder::new()
            .with_surface_type(ConfigSurfaceTypes::PBUFFER)
            .with_alpha_size(0)
            .with_depth_size(24)
            .with_stencil_size(8)
            .build();
        // SAFETY: a valid display and template.
        #[allow(unsafe_code)]
        let config = unsafe { display.find_configs(template)? }
            .next()
            .ok_or(glutin::error::ErrorKind::NotSupported("no PBUFFER config"))?;
        let attributes = ContextAttributesBuilder::new()
            .with_profile(GlProfile::Compatibility)
            .with_context_api(ContextApi::OpenGl(Some(Version::new(2, 0))))
            .build(None);
        // SAFETY: the config is the display's own; the attributes ask for what MuJoCo needs.
        #[allow(unsafe_code)]
        let context = unsafe { display.create_context(&config, &attributes)? };
        // MuJoCo draws into its own offscreen framebuffer: the window surface can be tiny.
        let one = NonZero::<u32>::MIN;
        let surface_attributes = SurfaceAttributesBuilder::<PbufferSurface>::new().build(one, one);
        // SAFETY: the config is the display's own; the size is non-zero.
        #[allow(unsafe_code)]
        let surface = unsafe { display.create_pbuffer_surface(&config, &surface_attributes)? };
        let context = context.make_current(&surface)?;
        Ok((context, surface))
    }
}

/// Renders frames of one environment (see the module docs).
pub struct Renderer {
    gl: Option<Gl>,
    /// Where the `gymnasium` camera looks, fixed at its first frame.
    gymnasium_lookat: Option<[f64; 3]>,
}

impl fmt::Debug for Renderer {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Renderer")
            .field("has_context", &self.gl.is_some())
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
            gl: None,
            gymnasium_lookat: None,
        }
    }

    /// Renders `env`'s current state. It changes no physics state.
    ///
    /// The `gymnasium` camera and the model's cameras draw as Gymnasium does (shadows and
    /// reflections on); `track` and `top`, made for videos, leave shadows and reflections out,
    /// which makes them about four times faster on a software EGL device.
    ///
    /// Errors: a bad size or an unknown camera (InvalidArgument), and no EGL on this machine
    /// ([`SimError::Render`], naming the packages to install).
    pub fn render(&mut self, env: &mut AntEnv, request: &FrameRequest) -> Result<Frame, SimError> {
        self.render_with(env, request, None)
    }

    /// [`Self::render`], with `overlay`'s marks drawn into the scene (any camera; they are
    /// made for `top`).
    pub fn render_with(
        &mut self,
        env: &mut AntEnv,
        request: &FrameRequest,
        overlay: Option<&Overlay>,
    ) -> Result<Frame, SimError> {
        request.validate()?;
        if request.camera == Camera::Gymnasium && self.gymnasium_lookat.is_none() {
            self.gymnasium_lookat = Some(median_geom_position(env));
        }
        let mut camera = camera_for(env, &request.camera, self.gymnasium_lookat)?;
        let gl = match &mut self.gl {
            Some(gl) => gl,
            None => self.gl.insert(Gl::new(env)?),
        };
        if !gl.gl.is_current() {
            gl.gl
                .make_current(&gl.surface)
                .map_err(|e| SimError::Render(format!("making the GL context current: {e}")))?;
        }
        if let Some(overlay) = overlay {
            let needed = gl.base_geoms + overlay.geoms();
            if gl.scene.ffi().maxgeom < i32::try_from(needed).unwrap_or(i32::MAX) {
                // Room for this overlay and some growth. Made before the flags are set: a new
                // scene starts with its own.
                gl.scene = MjvScene::new(env.model(), needed + needed / 2);
            }
        }
        let effects = matches!(request.camera, Camera::Gymnasium | Camera::Named(_));
        for flag in [MjtRndFlag::mjRND_SHADOW, MjtRndFlag::mjRND_REFLECTION] {
            gl.scene.flags_mut()[flag as usize] = u8::from(effects);
        }
        gl.scene.update(
            env.data_mut(),
            &MjvOption::default(),
            &MjvPerturb::default(),
            &mut camera,
        );
        if let Some(overlay) = overlay {
            let wall_top = env
                .config()
                .arena
                .walls()
                .iter()
                .map(|w| w.height)
                .fold(0.0, f64::max);
            overlay.draw(&mut gl.scene, wall_top);
        }
        let (w, h) = (request.width as usize, request.height as usize);
        let viewport = MjrRectangle::new(0, 0, request.width as i32, request.height as i32);
        gl.scene.render(&viewport, &gl.context);
        let mut rgb = vec![0u8; w * h * 3];
        let mut depth = request.depth.then(|| vec![0f32; w * h]);
        gl.context
            .read_pixels(Some(&mut rgb), depth.as_deref_mut(), &viewport)
            .map_err(|e| SimError::Render(format!("reading the frame: {e}")))?;
        // OpenGL's rows go bottom to top.
        flip_rows(&mut rgb, w * 3);
        if let Some(d) = depth.as_mut() {
            flip_rows(d, w);
            let (near, far) = near_far(env);
            for v in d.iter_mut() {
                *v = near / (1.0 - *v * (1.0 - near / far));
            }
        }
        Ok(Frame {
            width: request.width,
            height: request.height,
            rgb,
            depth,
        })
    }
}

/// Swaps rows end for end (`row` values each).
fn flip_rows<T>(pixels: &mut [T], row: usize) {
    let rows = pixels.len() / row;
    for r in 0..rows / 2 {
        let (top, bottom) = pixels.split_at_mut((rows - 1 - r) * row);
        top[r * row..(r + 1) * row].swap_with_slice(&mut bottom[..row]);
    }
}

/// The near and far clipping distances of the model's cameras, metres.
fn near_far(env: &AntEnv) -> (f32, f32) {
    let model = env.model();
    let extent = model.stat().extent as f32;
    let map = &model.vis().map;
    (map.znear * extent, map.zfar * extent)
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
