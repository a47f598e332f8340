//! [`Sim`]: a model and its `mjData`, stepped together.

use crate::model::{slice_or_empty, slice_or_empty_mut};
use crate::{ffi, Model};
use std::fmt;
use std::ptr::NonNull;

/// MuJoCo warnings raised during some steps, as a bit set over `mjtWarning`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Warnings(pub u8);

impl Warnings {
    const NAMES: [&'static str; ffi::mjtWarning__mjNWARNING as usize] = [
        "INERTIA",
        "CONTACTFULL",
        "CNSTRFULL",
        "VGEOMFULL",
        "BADQPOS",
        "BADQVEL",
        "BADQACC",
        "BADCTRL",
    ];

    pub fn is_empty(self) -> bool {
        self.0 == 0
    }

    /// True when MuJoCo found non-finite or huge state and reset the data: the step is garbage.
    pub fn diverged(self) -> bool {
        let bad = (1 << ffi::mjtWarning__mjWARN_BADQPOS)
            | (1 << ffi::mjtWarning__mjWARN_BADQVEL)
            | (1 << ffi::mjtWarning__mjWARN_BADQACC)
            | (1 << ffi::mjtWarning__mjWARN_BADCTRL);
        self.0 & bad != 0
    }

    pub fn names(self) -> impl Iterator<Item = &'static str> {
        (0..Self::NAMES.len())
            .filter(move |i| self.0 & (1 << i) != 0)
            .map(|i| Self::NAMES[i])
    }
}

impl std::ops::BitOrAssign for Warnings {
    fn bitor_assign(&mut self, rhs: Warnings) {
        self.0 |= rhs.0;
    }
}

impl fmt::Display for Warnings {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let names: Vec<_> = self.names().collect();
        if names.is_empty() {
            f.write_str("none")
        } else {
            f.write_str(&names.join("|"))
        }
    }
}

/// A model with its simulation data. The model stays mutable (tasks randomize body positions
/// at reset), which is why the two live in one owner rather than `Data` borrowing `Model`.
pub struct Sim {
    model: Model,
    data: NonNull<ffi::mjData>,
}

// SAFETY: model and data are plain heap memory owned here; no thread-local state in MuJoCo.
unsafe impl Send for Sim {}

impl Sim {
    pub fn new(model: Model) -> Sim {
        // SAFETY: valid model; mj_makeData returns null only when out of memory.
        let raw = unsafe { ffi::mj_makeData(model.raw()) };
        let data = NonNull::new(raw).expect("mj_makeData returned null (out of memory)");
        Sim { model, data }
    }

    pub fn model(&self) -> &Model {
        &self.model
    }

    /// Changing the model is allowed between steps (randomization, variants); the sizes stay.
    pub fn model_mut(&mut self) -> &mut Model {
        &mut self.model
    }

    fn d(&self) -> &ffi::mjData {
        unsafe { self.data.as_ref() }
    }

    fn warning_counts(&self) -> [i32; ffi::mjtWarning__mjNWARNING as usize] {
        self.d().warning.map(|w| w.number)
    }

    /// `n` calls of `mj_step` with the current ctrl; returns the warnings they raised.
    pub fn step(&mut self, n: usize) -> Warnings {
        let before = self.warning_counts();
        for _ in 0..n {
            // SAFETY: model and data belong together and are valid.
            unsafe { ffi::mj_step(self.model.raw(), self.data.as_ptr()) };
        }
        let after = self.warning_counts();
        let mut w = Warnings::default();
        for i in 0..before.len() {
            if after[i] != before[i] {
                w.0 |= 1 << i;
            }
        }
        w
    }

    pub fn forward(&mut self) {
        unsafe { ffi::mj_forward(self.model.raw(), self.data.as_ptr()) }
    }

    /// `mj_resetData`: qpos = qpos0, qvel = ctrl = act = 0, time = 0, warmstart and warnings cleared.
    pub fn reset(&mut self) {
        unsafe { ffi::mj_resetData(self.model.raw(), self.data.as_ptr()) }
    }

    pub fn time(&self) -> f64 {
        self.d().time
    }
    pub fn ncon(&self) -> usize {
        self.d().ncon as usize
    }
    pub fn nefc(&self) -> usize {
        self.d().nefc as usize
    }
    /// The geom pairs of the current contacts (after `forward` or `step`).
    pub fn contact_geoms(&self) -> Vec<(usize, usize)> {
        // SAFETY: `contact` holds `ncon` valid entries after a forward pass.
        let c = unsafe { crate::model::slice_or_empty(self.d().contact, self.ncon()) };
        c.iter()
            .map(|c| (c.geom1 as usize, c.geom2 as usize))
            .collect()
    }
}

/// Views of data arrays: `field() -> &[f64]` and `field_mut()`, sized from the model.
macro_rules! data_arrays {
    ($($field:ident, $field_mut:ident = $len:ident * $width:expr;)*) => {
        impl Sim {
            $(
                pub fn $field(&self) -> &[f64] {
                    let n = self.model.$len() * $width;
                    // SAFETY: mj_makeData allocated exactly this many elements.
                    unsafe { slice_or_empty(self.d().$field, n) }
                }
                pub fn $field_mut(&mut self) -> &mut [f64] {
                    let n = self.model.$len() * $width;
                    let p = unsafe { self.data.as_mut() }.$field;
                    unsafe { slice_or_empty_mut(p, n) }
                }
            )*
        }
    };
}

data_arrays! {
    qpos, qpos_mut = nq * 1;
    qvel, qvel_mut = nv * 1;
    qacc, qacc_mut = nv * 1;
    ctrl, ctrl_mut = nu * 1;
    act, act_mut = na * 1;
    xpos, xpos_mut = nbody * 3;
    xquat, xquat_mut = nbody * 4;
    site_xpos, site_xpos_mut = nsite * 3;
    geom_xpos, geom_xpos_mut = ngeom * 3;
    sensordata, sensordata_mut = nsensordata * 1;
}

impl Sim {
    pub fn body_xpos(&self, body: usize) -> [f64; 3] {
        let p = &self.xpos()[3 * body..3 * body + 3];
        [p[0], p[1], p[2]]
    }
    pub fn body_xquat(&self, body: usize) -> [f64; 4] {
        let q = &self.xquat()[4 * body..4 * body + 4];
        [q[0], q[1], q[2], q[3]]
    }
    pub fn site_pos_world(&self, site: usize) -> [f64; 3] {
        let p = &self.site_xpos()[3 * site..3 * site + 3];
        [p[0], p[1], p[2]]
    }
}

impl Clone for Sim {
    /// A deep copy of model and data (state, warmstart and all).
    fn clone(&self) -> Sim {
        let model = self.model.clone();
        let raw = unsafe { ffi::mj_makeData(model.raw()) };
        let data = NonNull::new(raw).expect("mj_makeData returned null (out of memory)");
        unsafe { ffi::mj_copyData(data.as_ptr(), model.raw(), self.data.as_ptr()) };
        Sim { model, data }
    }
}

impl Drop for Sim {
    fn drop(&mut self) {
        unsafe { ffi::mj_deleteData(self.data.as_ptr()) }
    }
}

impl Sim {
    /// The raw pointers, for code that must call the C API itself (benchmarks of bare
    /// `mj_step`). They stay valid while `self` lives and is not moved.
    pub fn raw_parts(&mut self) -> (*const ffi::mjModel, *mut ffi::mjData) {
        (self.model.raw(), self.data.as_ptr())
    }
}
