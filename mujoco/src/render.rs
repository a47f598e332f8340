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

/// MuJoCo's GL function table is process-global (glad, filled by `mjr_makeContext`) and an
/// OSMesa context is current per thread: renderers take turns rather than rely on both being
/// thread-safe. (The crash once blamed on concurrency was libOSMesa being unloaded under a
/// live table; it is now loaded once and never unloaded.)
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

// SAFETY: plain C function pointers.
unsafe impl Sync for OsMesaLib {}
unsafe impl Send for OsMesaLib {}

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

/// libOSMesa's entry points, loaded once and never unloaded: MuJoCo's GL loader keeps
/// function pointers into the library, so unloading it with the last context would leave
/// them dangling for the next renderer.
struct OsMesaLib {
    create: CreateContextExt,
    make_current: MakeCurrent,
    destroy: DestroyContext,
}

fn osmesa() -> Result<&'static OsMesaLib, RenderError> {
    static LIB: std::sync::OnceLock<Result<OsMesaLib, String>> = std::sync::OnceLock::new();
    LIB.get_or_init(|| {
        use libloading::os::unix::{Library, RTLD_GLOBAL, RTLD_NOW};
        // Global, so that MuJoCo's GL loader (which dlopens libOSMesa.so itself and asks
        // OSMesaGetProcAddress) and these contexts share one library.
        let lib = ["libOSMesa.so", "libOSMesa.so.8"]
            .iter()
            .find_map(|n| unsafe { Library::open(Some(n), RTLD_NOW | RTLD_GLOBAL) }.ok())
            .ok_or_else(|| "libOSMesa.so not found".to_string())?;
        let sym = |name: &[u8]| -> Result<*mut c_void, String> {
            unsafe { lib.get::<*mut c_void>(name) }
                .map(|s| *s)
                .map_err(|e| e.to_string())
        };
        // SAFETY: the symbols have these C signatures (GL/osmesa.h).
        let l = unsafe {
            OsMesaLib {
                create: std::mem::transmute::<*mut c_void, CreateContextExt>(sym(
                    b"OSMesaCreateContextExt\0",
                )?),
                make_current: std::mem::transmute::<*mut c_void, MakeCurrent>(sym(
                    b"OSMesaMakeCurrent\0",
                )?),
                destroy: std::mem::transmute::<*mut c_void, DestroyContext>(sym(
                    b"OSMesaDestroyContext\0",
                )?),
            }
        };
        std::mem::forget(lib);
        Ok(l)
    })
    .as_ref()
    .map_err(|e| RenderError::NoGl(e.clone()))
}

/// An OSMesa context, made current before every use.
struct OsMesa {
    ctx: *mut c_void,
    make_current: MakeCurrent,
    destroy: DestroyContext,
    /// The default framebuffer OSMesa draws into (MuJoCo renders to its own offscreen one).
    buffer: Vec<u8>,
}

impl OsMesa {
    fn new() -> Result<OsMesa, RenderError> {
        let OsMesaLib {
            create,
            make_current,
            destroy,
        } = *osmesa()?;
        let ctx = unsafe { create(OSMESA_RGBA, 24, 8, 0, std::ptr::null_mut()) };
        if ctx.is_null() {
            return Err(RenderError::NoGl("OSMesaCreateContextExt failed".into()));
        }
        let mut gl = OsMesa {
            ctx,
            make_current,
            destroy,
            buffer: vec![0u8; 64 * 64 * 4],
        };
        if let Err(e) = gl.bind() {
            gl.free();
            return Err(e);
        }
        Ok(gl)
    }

    /// Makes this context current on the calling thread. Done before every use, under the
    /// lock: another renderer may have been made current (on another thread) in between.
    fn bind(&mut self) -> Result<(), RenderError> {
        let buf = self.buffer.as_mut_ptr().cast();
        if unsafe { (self.make_current)(self.ctx, buf, GL_UNSIGNED_BYTE, 64, 64) } == 0 {
            return Err(RenderError::NoGl("OSMesaMakeCurrent failed".into()));
        }
        Ok(())
    }
}

impl OsMesa {
    /// Frees the context; called by its owner under the lock (a `Drop` here could not take
    /// the lock that `Renderer::new` already holds).
    fn free(&mut self) {
        if !self.ctx.is_null() {
            unsafe { (self.destroy)(self.ctx) };
            self.ctx = std::ptr::null_mut();
        }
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
        self.gl.bind()?;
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
        // SAFETY: made in `new`, freed once, with the GL context still alive and current.
        if self.gl.bind().is_ok() {
            unsafe { mjr_freeContext(self.context.as_mut_ptr()) };
        }
        unsafe { mjv_freeScene(self.scene.as_mut_ptr()) };
        self.gl.free();
    }
}
