//! Rotation helpers of adroit-tasks §1.7 (quaternions are (w, x, y, z)).

/// Hamilton product a ⊗ b.
fn mul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    [
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    ]
}

/// `qx(ex) ⊗ qy(ey) ⊗ qz(ez)`: intrinsic x-y-z, MuJoCo's `eulerseq="xyz"`.
pub fn euler2quat(e: [f64; 3]) -> [f64; 4] {
    let h = |t: f64| ((t / 2.0).cos(), (t / 2.0).sin());
    let (cx, sx) = h(e[0]);
    let (cy, sy) = h(e[1]);
    let (cz, sz) = h(e[2]);
    mul(
        mul([cx, sx, 0.0, 0.0], [cy, 0.0, sy, 0.0]),
        [cz, 0.0, 0.0, sz],
    )
}

/// The inverse of [`euler2quat`], through the rotation matrix as §1.7 prescribes.
pub fn quat2euler(q: [f64; 4]) -> [f64; 3] {
    const EPS: f64 = f64::EPSILON;
    let [w, x, y, z] = q;
    let n = w * w + x * x + y * y + z * z;
    let s = if n > EPS { 2.0 / n } else { 0.0 };
    let r00 = 1.0 - s * (y * y + z * z);
    let r01 = s * (x * y - w * z);
    let r02 = s * (x * z + w * y);
    let r10 = s * (x * y + w * z);
    let r11 = 1.0 - s * (x * x + z * z);
    let r12 = s * (y * z - w * x);
    let r22 = 1.0 - s * (x * x + y * y);
    let cy = (r22 * r22 + r12 * r12).sqrt();
    if cy > 4.0 * EPS {
        [-r12.atan2(r22), -(-r02).atan2(cy), -r01.atan2(r00)]
    } else {
        [0.0, -(-r02).atan2(cy), -(-r10).atan2(r11)]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pen_seed0_quaternion() {
        // adroit-tasks §9: euler (0.2739233746, −0.4604265725, 0).
        let q = euler2quat([0.2739233746, -0.4604265725, 0.0]);
        let want = [0.9645002083, 0.1329318180, -0.2260483251, -0.0311550112];
        for i in 0..4 {
            assert!((q[i] - want[i]).abs() < 1e-9, "{q:?}");
        }
    }

    #[test]
    fn quat2euler_inverts_euler2quat() {
        for e in [
            [0.3, -0.2, 1.1],
            [-1.0, 0.5, -2.0],
            [0.0, 0.0, 0.0],
            [1.2, -1.3, 0.1],
        ] {
            let back = quat2euler(euler2quat(e));
            for i in 0..3 {
                assert!((back[i] - e[i]).abs() < 1e-12, "{e:?} -> {back:?}");
            }
        }
    }
}
