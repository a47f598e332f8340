//! [`Model`]: a compiled `mjModel`.

use crate::{ffi, init, MjError};
use std::ffi::{CStr, CString};
use std::fmt;
use std::path::Path;
use std::ptr::NonNull;

/// The kinds of named objects the tasks look up.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ObjKind {
    Body,
    Joint,
    Geom,
    Site,
    Actuator,
    Sensor,
    Camera,
}

impl ObjKind {
    fn raw(self) -> ffi::mjtObj {
        match self {
            ObjKind::Body => ffi::mjtObj__mjOBJ_BODY,
            ObjKind::Joint => ffi::mjtObj__mjOBJ_JOINT,
            ObjKind::Geom => ffi::mjtObj__mjOBJ_GEOM,
            ObjKind::Site => ffi::mjtObj__mjOBJ_SITE,
            ObjKind::Actuator => ffi::mjtObj__mjOBJ_ACTUATOR,
            ObjKind::Sensor => ffi::mjtObj__mjOBJ_SENSOR,
            ObjKind::Camera => ffi::mjtObj__mjOBJ_CAMERA,
        }
    }
}

impl fmt::Display for ObjKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            ObjKind::Body => "body",
            ObjKind::Joint => "joint",
            ObjKind::Geom => "geom",
            ObjKind::Site => "site",
            ObjKind::Actuator => "actuator",
            ObjKind::Sensor => "sensor",
            ObjKind::Camera => "camera",
        })
    }
}

/// A compiled MuJoCo model. Owns its `mjModel`.
pub struct Model {
    ptr: NonNull<ffi::mjModel>,
    /// Where it came from, for error messages.
    origin: String,
}

// SAFETY: an mjModel is plain heap memory with no thread affinity; &Model only reads it.
unsafe impl Send for Model {}
unsafe impl Sync for Model {}

const ERR_LEN: usize = 1000;

impl Model {
    /// Loads and compiles an MJCF file; includes, meshes and textures resolve relative to it.
    pub fn from_xml_path(path: impl AsRef<Path>) -> Result<Model, MjError> {
        init()?;
        let path = path.as_ref();
        let origin = path.display().to_string();
        if !path.is_file() {
            return Err(MjError::Load {
                path: origin,
                message: "no such file".into(),
            });
        }
        let c_path = CString::new(origin.as_bytes()).map_err(|_| MjError::Load {
            path: origin.clone(),
            message: "path contains NUL".into(),
        })?;
        Self::load(&c_path, std::ptr::null(), origin)
    }

    /// Compiles an MJCF document given as a string. Its `<include>`s, meshes and textures are
    /// looked up in `dir` (as if the string were a file there): the string is placed in a
    /// virtual file system inside `dir`, so nothing is written to disk.
    pub fn from_xml_str(xml: &str, dir: impl AsRef<Path>) -> Result<Model, MjError> {
        init()?;
        let dir = dir.as_ref();
        let origin = format!("<string in {}>", dir.display());
        let name = format!("{}/__soil_inline__.xml", dir.display());
        let vfs = Vfs::with_file(&name, xml.as_bytes()).map_err(|message| MjError::Load {
            path: origin.clone(),
            message,
        })?;
        let c_name = CString::new(name).map_err(|_| MjError::Load {
            path: origin.clone(),
            message: "path contains NUL".into(),
        })?;
        Self::load(&c_name, vfs.raw(), origin)
    }

    fn load(path: &CStr, vfs: *const ffi::mjVFS, origin: String) -> Result<Model, MjError> {
        let mut err = vec![0 as std::os::raw::c_char; ERR_LEN];
        // SAFETY: valid C string, VFS pointer null or live for the call, error buffer of ERR_LEN.
        let raw = unsafe { ffi::mj_loadXML(path.as_ptr(), vfs, err.as_mut_ptr(), ERR_LEN as i32) };
        let message = unsafe { CStr::from_ptr(err.as_ptr()) }
            .to_string_lossy()
            .into_owned();
        match NonNull::new(raw) {
            Some(ptr) => {
                if !message.is_empty() {
                    tracing::warn!(target: "mujoco", "{origin}: {message}");
                }
                Ok(Model { ptr, origin })
            }
            None => Err(MjError::Load {
                path: origin,
                message: if message.is_empty() {
                    "unknown error".into()
                } else {
                    message
                },
            }),
        }
    }

    pub fn origin(&self) -> &str {
        &self.origin
    }

    pub(crate) fn raw(&self) -> *const ffi::mjModel {
        self.ptr.as_ptr()
    }

    fn m(&self) -> &ffi::mjModel {
        // SAFETY: owned, valid for self's lifetime.
        unsafe { self.ptr.as_ref() }
    }

    fn m_mut(&mut self) -> &mut ffi::mjModel {
        unsafe { self.ptr.as_mut() }
    }

    /// Id of the named object, or an error naming the object, its kind and the model.
    pub fn id(&self, kind: ObjKind, name: &str) -> Result<usize, MjError> {
        let unknown = || MjError::UnknownName {
            kind,
            name: name.into(),
            model: self.origin.clone(),
        };
        let c_name = CString::new(name).map_err(|_| unknown())?;
        // SAFETY: valid model and C string.
        let id = unsafe { ffi::mj_name2id(self.raw(), kind.raw() as i32, c_name.as_ptr()) };
        usize::try_from(id).map_err(|_| unknown())
    }

    /// Name of object `id` of `kind`, if it has one.
    pub fn name(&self, kind: ObjKind, id: usize) -> Option<String> {
        let p = unsafe { ffi::mj_id2name(self.raw(), kind.raw() as i32, id as i32) };
        (!p.is_null()).then(|| unsafe { CStr::from_ptr(p) }.to_string_lossy().into_owned())
    }

    pub fn nq(&self) -> usize {
        self.m().nq as usize
    }
    pub fn nv(&self) -> usize {
        self.m().nv as usize
    }
    pub fn nu(&self) -> usize {
        self.m().nu as usize
    }
    pub fn na(&self) -> usize {
        self.m().na as usize
    }
    pub fn nbody(&self) -> usize {
        self.m().nbody as usize
    }
    pub fn njnt(&self) -> usize {
        self.m().njnt as usize
    }
    pub fn ngeom(&self) -> usize {
        self.m().ngeom as usize
    }
    pub fn nsite(&self) -> usize {
        self.m().nsite as usize
    }
    pub fn nsensor(&self) -> usize {
        self.m().nsensor as usize
    }
    pub fn nsensordata(&self) -> usize {
        self.m().nsensordata as usize
    }
    pub fn ncam(&self) -> usize {
        self.m().ncam as usize
    }
    /// The offscreen framebuffer MuJoCo's renderer allocates (`<visual><global offwidth>`).
    pub fn set_offscreen_size(&mut self, width: u32, height: u32) {
        let g = &mut self.m_mut().vis.global;
        g.offwidth = width as i32;
        g.offheight = height as i32;
    }
    /// Explicit contact pairs (`<contact><pair>`).
    pub fn npair(&self) -> usize {
        self.m().npair as usize
    }
    pub fn timestep(&self) -> f64 {
        self.m().opt.timestep
    }
}

/// Read-only and mutable slice views of model arrays: `name(len)` → `name()`, `name_mut()`.
macro_rules! model_arrays {
    ($($field:ident, $field_mut:ident : $ty:ty = $count:ident * $width:expr;)*) => {
        impl Model {
            $(
                pub fn $field(&self) -> &[$ty] {
                    let n = self.m().$count as usize * $width;
                    // SAFETY: MuJoCo allocates exactly count × width elements for this field.
                    unsafe { slice_or_empty(self.m().$field, n) }
                }
                pub fn $field_mut(&mut self) -> &mut [$ty] {
                    let n = self.m().$count as usize * $width;
                    let p = self.m_mut().$field;
                    unsafe { slice_or_empty_mut(p, n) }
                }
            )*
        }
    };
}

const NGAIN: usize = ffi::mjNGAIN as usize;
const NBIAS: usize = ffi::mjNBIAS as usize;

model_arrays! {
    body_pos, body_pos_mut: f64 = nbody * 3;
    body_quat, body_quat_mut: f64 = nbody * 4;
    body_mass, body_mass_mut: f64 = nbody * 1;
    body_inertia, body_inertia_mut: f64 = nbody * 3;
    body_parentid, body_parentid_mut: i32 = nbody * 1;
    body_geomadr, body_geomadr_mut: i32 = nbody * 1;
    body_geomnum, body_geomnum_mut: i32 = nbody * 1;
    site_pos, site_pos_mut: f64 = nsite * 3;
    site_bodyid, site_bodyid_mut: i32 = nsite * 1;
    jnt_qposadr, jnt_qposadr_mut: i32 = njnt * 1;
    jnt_dofadr, jnt_dofadr_mut: i32 = njnt * 1;
    jnt_bodyid, jnt_bodyid_mut: i32 = njnt * 1;
    jnt_range, jnt_range_mut: f64 = njnt * 2;
    geom_bodyid, geom_bodyid_mut: i32 = ngeom * 1;
    geom_contype, geom_contype_mut: i32 = ngeom * 1;
    geom_conaffinity, geom_conaffinity_mut: i32 = ngeom * 1;
    geom_rgba, geom_rgba_mut: f32 = ngeom * 4;
    geom_size, geom_size_mut: f64 = ngeom * 3;
    geom_type, geom_type_mut: i32 = ngeom * 1;
    geom_condim, geom_condim_mut: i32 = ngeom * 1;
    geom_matid, geom_matid_mut: i32 = ngeom * 1;
    geom_friction, geom_friction_mut: f64 = ngeom * 3;
    actuator_ctrlrange, actuator_ctrlrange_mut: f64 = nu * 2;
    actuator_gainprm, actuator_gainprm_mut: f64 = nu * NGAIN;
    actuator_biasprm, actuator_biasprm_mut: f64 = nu * NBIAS;
    sensor_adr, sensor_adr_mut: i32 = nsensor * 1;
}

impl Model {
    /// Gain parameters of actuator `i` (MuJoCo keeps `mjNGAIN` per actuator).
    pub fn gainprm_of(&mut self, i: usize) -> &mut [f64] {
        &mut self.actuator_gainprm_mut()[i * NGAIN..(i + 1) * NGAIN]
    }
    pub fn biasprm_of(&mut self, i: usize) -> &mut [f64] {
        &mut self.actuator_biasprm_mut()[i * NBIAS..(i + 1) * NBIAS]
    }
}

impl Clone for Model {
    fn clone(&self) -> Model {
        // SAFETY: copying a valid model into a fresh allocation.
        let raw = unsafe { ffi::mj_copyModel(std::ptr::null_mut(), self.raw()) };
        Model {
            ptr: NonNull::new(raw).expect("mj_copyModel returned null (out of memory)"),
            origin: self.origin.clone(),
        }
    }
}

impl Drop for Model {
    fn drop(&mut self) {
        unsafe { ffi::mj_deleteModel(self.ptr.as_ptr()) }
    }
}

impl fmt::Debug for Model {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Model")
            .field("origin", &self.origin)
            .field("nq", &self.nq())
            .field("nu", &self.nu())
            .finish()
    }
}

pub(crate) unsafe fn slice_or_empty<'a, T>(p: *const T, n: usize) -> &'a [T] {
    if n == 0 || p.is_null() {
        &[]
    } else {
        unsafe { std::slice::from_raw_parts(p, n) }
    }
}

pub(crate) unsafe fn slice_or_empty_mut<'a, T>(p: *mut T, n: usize) -> &'a mut [T] {
    if n == 0 || p.is_null() {
        &mut []
    } else {
        unsafe { std::slice::from_raw_parts_mut(p, n) }
    }
}

/// MuJoCo's virtual file system (a 2 MB struct of fixed arrays, so it lives on the heap).
struct Vfs(Box<std::mem::MaybeUninit<ffi::mjVFS>>);

impl Vfs {
    fn with_file(name: &str, contents: &[u8]) -> Result<Vfs, String> {
        let mut vfs = Vfs(Box::new_uninit());
        unsafe { ffi::mj_defaultVFS(vfs.0.as_mut_ptr()) };
        let c_name = CString::new(name).map_err(|_| "file name contains NUL".to_string())?;
        let size =
            i32::try_from(contents.len()).map_err(|_| "XML larger than 2 GiB".to_string())?;
        // SAFETY: the VFS is initialized; makeEmptyFile allocates `size` bytes we then fill.
        match unsafe { ffi::mj_makeEmptyFileVFS(vfs.0.as_mut_ptr(), c_name.as_ptr(), size) } {
            0 => {}
            1 => return Err("virtual file system is full".into()),
            _ => return Err("virtual file name is too long or repeated".into()),
        }
        let v = unsafe { vfs.0.assume_init_mut() };
        let i = (v.nfile - 1) as usize;
        unsafe {
            std::ptr::copy_nonoverlapping(
                contents.as_ptr(),
                v.filedata[i] as *mut u8,
                contents.len(),
            );
        }
        Ok(vfs)
    }

    fn raw(&self) -> *const ffi::mjVFS {
        self.0.as_ptr()
    }
}

impl Drop for Vfs {
    fn drop(&mut self) {
        unsafe { ffi::mj_deleteVFS(self.0.as_mut_ptr()) }
    }
}
