//! Offscreen rendering with MuJoCo 2.2.2's own renderer (`mjv_*` / `mjr_*`) into an OpenGL
//! context from Mesa's OSMesa: no display, no window, software rasterisation, so the same
//! state gives the same pixels on the same machine. OSMesa is loaded at run time, so nothing
//! but `soil render` needs it (Debian: `libosmesa6-dev`, which `deploy/setup.sh` installs).

use crate::{ffi, init, MjError, Model, ObjKind, Sim};
use std::ffi::{c_int, c_uint, c_void};
use std::mem::MaybeUninit;

/// Why rendering could not start or a camera could not be used.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error("offscreen rendering needs Mesa's OSMesa ({0}); install it with `sudo apt-get install libosmesa6-dev`")]
    NoGl(String),
    #[error("no camera named {name:?} in {model}; it has: {known}")]
    UnknownCamera {
        name: String,
        model: String,
        known: String,
    },
    #[error("image size {0}×{1}: width and height must be 1..=4096")]
    Size(u32, u32),
    #[error(transparent)]
    Mujoco(#[from] MjError),
}

/// Where the picture is taken from.
#[derive(Debug, Clone, PartialEq)]
pub enum Camera {
    /// A camera of the model, by name (`fixed`, `vil_camera`, `view_1`, ...).
    Named(String),
    /// MuJoCo's free camera looking at `lookat` from `distance` (m), `azimuth` and
    /// `elevation` (degrees).
    Free {
        lookat: [f64; 3],
        distance: f64,
        azimuth: f64,
        elevation: f64,
    },
}

/// An RGB image, rows top to bottom.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Image {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
}

/// MuJoCo's GL function table is process-global (glad, filled by `mjr_makeContext`): two
/// threads making or using contexts at once crash it, so renderers take turns.
static GL_LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn gl_lock() -> std::sync::MutexGuard<'static, ()> {
    GL_LOCK.lock().unwrap_or_else(|p| p.into_inner())
}

const OSMESA_RGBA: c_uint = 0x1908;
const GL_UNSIGNED_BYTE: c_uint = 0x1401;

type CreateContextExt =
    unsafe extern "C" fn(c_uint, c_int, c_int, c_int, *mut c_void) -> *mut c_void;
type MakeCurrent = unsafe extern "C" fn(*mut c_void, *mut c_void, c_uint, c_int, c_int) -> u8;
type DestroyContext = unsafe extern "C" fn(*mut c_void);

unsafe extern "C" {
    fn mjv_makeScene(m: *const ffi::mjModel, scn: *mut ffi::mjvScene, maxgeom: c_int);
    fn mjv_freeScene(scn: *mut ffi::mjvScene);
    fn mjv_updateScene(
        m: *const ffi::mjModel,
        d: *mut ffi::mjData,
        opt: *const ffi::mjvOption,
        pert: *const ffi::mjvPerturb,
        cam: *mut ffi::mjvCamera,
        catmask: c_int,
        scn: *mut ffi::mjvScene,
    );
    fn mjr_defaultContext(con: *mut ffi::mjrContext);
    fn mjr_makeContext(m: *const ffi::mjModel, con: *mut ffi::mjrContext, fontscale: c_int);
    fn mjr_freeContext(con: *mut ffi::mjrContext);
    fn mjr_setBuffer(framebuffer: c_int, con: *mut ffi::mjrContext);
    fn mjr_render(viewport: ffi::mjrRect, scn: *mut ffi::mjvScene, con: *const ffi::mjrContext);
    fn mjr_readPixels(
        rgb: *mut u8,
        depth: *mut f32,
        viewport: ffi::mjrRect,
        con: *const ffi::mjrContext,
    );
}

/// An OSMesa context, current on the thread that made it.
struct OsMesa {
    _lib: libloading::os::unix::Library,
    ctx: *mut c_void,
    destroy: DestroyContext,
    /// The default framebuffer OSMesa draws into (MuJoCo renders to its own offscreen one).
    _buffer: Vec<u8>,
}

impl OsMesa {
    fn new() -> Result<OsMesa, RenderError> {
        use libloading::os::unix::{Library, RTLD_GLOBAL, RTLD_NOW};
        // Global, so that MuJoCo's GL loader (which dlopens libOSMesa.so itself and asks
        // OSMesaGetProcAddress) and this context share one library.
        let lib = ["libOSMesa.so", "libOSMesa.so.8"]
            .iter()
            .find_map(|n| unsafe { Library::open(Some(n), RTLD_NOW | RTLD_GLOBAL) }.ok())
            .ok_or_else(|| RenderError::NoGl("libOSMesa.so not found".into()))?;
        let sym = |name: &[u8]| -> Result<*mut c_void, RenderError> {
            unsafe { lib.get::<*mut c_void>(name) }
                .map(|s| *s)
                .map_err(|e| RenderError::NoGl(e.to_string()))
        };
        // SAFETY: the symbols have these C signatures (GL/osmesa.h).
        let (create, make_current, destroy): (CreateContextExt, MakeCurrent, DestroyContext) = unsafe {
            (
                std::mem::transmute::<*mut c_void, CreateContextExt>(sym(
                    b"OSMesaCreateContextExt\0",
                )?),
                std::mem::transmute::<*mut c_void, MakeCurrent>(sym(b"OSMesaMakeCurrent\0")?),
                std::mem::transmute::<*mut c_void, DestroyContext>(sym(b"OSMesaDestroyContext\0")?),
            )
        };
        let ctx = unsafe { create(OSMESA_RGBA, 24, 8, 0, std::ptr::null_mut()) };
        if ctx.is_null() {
            return Err(RenderError::NoGl("OSMesaCreateContextExt failed".into()));
        }
        let (w, h) = (64, 64);
        let mut buffer = vec![0u8; w * h * 4];
        if unsafe {
            make_current(
                ctx,
                buffer.as_mut_ptr().cast(),
                GL_UNSIGNED_BYTE,
                w as c_int,
                h as c_int,
            )
        } == 0
        {
            unsafe { destroy(ctx) };
            return Err(RenderError::NoGl("OSMesaMakeCurrent failed".into()));
        }
        Ok(OsMesa {
            _lib: lib,
            ctx,
            destroy,
            _buffer: buffer,
        })
    }
}

impl Drop for OsMesa {
    fn drop(&mut self) {
        unsafe { (self.destroy)(self.ctx) }
    }
}

/// A renderer for one model at one resolution. Not `Send`: the GL context is current on the
/// thread that made it.
pub struct Renderer {
    width: u32,
    height: u32,
    scene: Box<MaybeUninit<ffi::mjvScene>>,
    context: Box<MaybeUninit<ffi::mjrContext>>,
    option: ffi::mjvOption,
    // Dropped last: scene and context free their GL objects first (see Drop).
    gl: OsMesa,
}

impl Renderer {
    /// Uploads `model`'s meshes and textures into a new context for `width × height` images.
    pub fn new(model: &Model, width: u32, height: u32) -> Result<Renderer, RenderError> {
        init()?;
        if !(1..=4096).contains(&width) || !(1..=4096).contains(&height) {
            return Err(RenderError::Size(width, height));
        }
        let _turn = gl_lock();
        let gl = OsMesa::new()?;
        // The offscreen buffer is sized from the model's visual settings: a copy with ours.
        let mut sized = model.clone();
        sized.set_offscreen_size(width, height);
        let mut scene = Box::new(MaybeUninit::<ffi::mjvScene>::uninit());
        let mut context = Box::new(MaybeUninit::<ffi::mjrContext>::uninit());
        let mut option = MaybeUninit::<ffi::mjvOption>::uninit();
        // SAFETY: default-initialise, then allocate, the C structs MuJoCo owns the insides of.
        unsafe {
            ffi::mjv_defaultScene(scene.as_mut_ptr());
            ffi::mjv_defaultOption(option.as_mut_ptr());
            mjr_defaultContext(context.as_mut_ptr());
            mjv_makeScene(sized.raw(), scene.as_mut_ptr(), 4000);
            mjr_makeContext(
                sized.raw(),
                context.as_mut_ptr(),
                ffi::mjtFontScale__mjFONTSCALE_150 as c_int,
            );
            mjr_setBuffer(
                ffi::mjtFramebuffer__mjFB_OFFSCREEN as c_int,
                context.as_mut_ptr(),
            );
        }
        Ok(Renderer {
            width,
            height,
            scene,
            context,
            option: unsafe { option.assume_init() },
            gl,
        })
    }

    pub fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// Checks a camera against `model` (so that a bad name fails before any frame).
    pub fn check_camera(model: &Model, camera: &Camera) -> Result<(), RenderError> {
        if let Camera::Named(name) = camera {
            if model.id(ObjKind::Camera, name).is_err() {
                let known: Vec<String> = (0..model.ncam())
                    .filter_map(|i| model.name(ObjKind::Camera, i))
                    .collect();
                return Err(RenderError::UnknownCamera {
                    name: name.clone(),
                    model: model.origin().to_string(),
                    known: if known.is_empty() {
                        "none".into()
                    } else {
                        known.join(", ")
                    },
                });
            }
        }
        Ok(())
    }

    /// Renders the simulation's current state (as of its last forward pass or step).
    pub fn render(&mut self, sim: &mut Sim, camera: &Camera) -> Result<Image, RenderError> {
        Renderer::check_camera(sim.model(), camera)?;
        let mut cam = MaybeUninit::<ffi::mjvCamera>::uninit();
        unsafe { ffi::mjv_defaultCamera(cam.as_mut_ptr()) };
        let mut cam = unsafe { cam.assume_init() };
        match camera {
            Camera::Named(name) => {
                cam.type_ = ffi::mjtCamera__mjCAMERA_FIXED as c_int;
                cam.fixedcamid = sim.model().id(ObjKind::Camera, name)? as c_int;
            }
            Camera::Free {
                lookat,
                distance,
                azimuth,
                elevation,
            } => {
                cam.type_ = ffi::mjtCamera__mjCAMERA_FREE as c_int;
                cam.lookat = *lookat;
                cam.distance = *distance;
                cam.azimuth = *azimuth;
                cam.elevation = *elevation;
            }
        }
        let viewport = ffi::mjrRect {
            left: 0,
            bottom: 0,
            width: self.width as c_int,
            height: self.height as c_int,
        };
        let (w, h) = (self.width as usize, self.height as usize);
        let mut flipped = vec![0u8; w * h * 3];
        let (m, d) = sim.raw_parts();
        let _turn = gl_lock();
        // SAFETY: model and data belong together; scene and context were made for this model
        // (same sizes), and the context is current on this thread (Renderer is not Send).
        unsafe {
            mjv_updateScene(
                m,
                d,
                &self.option,
                std::ptr::null(),
                &mut cam,
                ffi::mjtCatBit__mjCAT_ALL as c_int,
                self.scene.as_mut_ptr(),
            );
            mjr_render(viewport, self.scene.as_mut_ptr(), self.context.as_ptr());
            mjr_readPixels(
                flipped.as_mut_ptr(),
                std::ptr::null_mut(),
                viewport,
                self.context.as_ptr(),
            );
        }
        // OpenGL's rows run bottom to top.
        let mut rgb = Vec::with_capacity(w * h * 3);
        for row in flipped.chunks_exact(w * 3).rev() {
            rgb.extend_from_slice(row);
        }
        Ok(Image {
            width: self.width,
            height: self.height,
            rgb,
        })
    }
}

impl Drop for Renderer {
    fn drop(&mut self) {
        let _turn = gl_lock();
        // SAFETY: made in `new`, freed once, while the GL context (self.gl) is still alive.
        unsafe {
            mjr_freeContext(self.context.as_mut_ptr());
            mjv_freeScene(self.scene.as_mut_ptr());
        }
        let _ = &self.gl;
    }
}
