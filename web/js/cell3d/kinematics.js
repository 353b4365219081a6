// Forward kinematics of the cell's arms in the page (thesis A.2 eq. A.1, 3.3.4), from GET /api/cell/geometry.
//
// The same modified (Craig) DH chain as shared/kinematics/robots.py (``_chain``), step for step:
//   T_{i-1,i} = Rx(alpha_{i-1}) Tx(a_{i-1}) Rz(theta_i) Tz(d_i),  theta = joint_sign * q + joint_offset,
// started at the base pose T_0_R, so the frames come out in the basis frame 0; then the instrument
// (shared/kinematics/trocar.py, shared/collision/models.py): T_0_W = T_0_F Rz(roll) Tz(l) Ry(-pi/2) Rz(wrist)
// Tx(w), whose origin is the virtual instrument point V, and T_0_V = T_0_W Ry(yaw).
// cos/sin of the link twists are rounded to 0 / +-1 as the Python model does (its twists are 0 or +-90 deg).
// tests/web/test_cell_view.py holds this module to the Python kinematics within 1e-9 m.
//
// Plain numbers, no three.js: the frames are {x, y, z, p} (axis columns and origin, each [3]).

/** The arm's chain constants, once per arm. ``arm`` is one entry of the geometry's ``arms``. */
export function chainOf(arm) {
  const { alpha, a, d, joint_sign: sign, joint_offset: offset } = arm.dh;
  const T = arm.T_0_R;
  return {
    ca: alpha.map((v) => Math.round(Math.cos(v)) + 0),
    sa: alpha.map((v) => Math.round(Math.sin(v)) + 0),
    a, d, sign, offset,
    base: {
      x: [T[0][0], T[1][0], T[2][0]],
      y: [T[0][1], T[1][1], T[2][1]],
      z: [T[0][2], T[1][2], T[2][2]],
      p: [T[0][3], T[1][3], T[2][3]],
    },
    inst: arm.instrument,
  };
}

const lin2 = (s, u, t, v) => [s * u[0] + t * v[0], s * u[1] + t * v[1], s * u[2] + t * v[2]];

/**
 * Frames 0..6 of the robot (0 = base, 6 = flange) and, with an instrument, the wrist frame W (index 7),
 * in frame 0. ``q``: 6 controller joints, rad; ``instrument``: [roll, wrist, yaw, jaw] rad (or null).
 */
export function frames(chain, q, instrument = null) {
  let { x, y, z, p } = chain.base;
  const out = [{ x, y, z, p }];
  for (let i = 0; i < 6; i++) {
    const ca = chain.ca[i];
    const sa = chain.sa[i];
    // the x axis stays, y and z turn about it by alpha_{i-1}; then Tx(a) Rz(theta) Tz(d)
    const ya = lin2(ca, y, sa, z);
    const za = lin2(ca, z, -sa, y);
    p = [
      p[0] + chain.a[i] * x[0] + chain.d[i] * za[0],
      p[1] + chain.a[i] * x[1] + chain.d[i] * za[1],
      p[2] + chain.a[i] * x[2] + chain.d[i] * za[2],
    ];
    const th = chain.sign[i] * q[i] + chain.offset[i];
    const c = Math.cos(th);
    const s = Math.sin(th);
    const xn = lin2(c, x, s, ya);
    y = lin2(c, ya, -s, x);
    x = xn;
    z = za;
    out.push({ x, y, z, p });
  }
  if (chain.inst && instrument) {
    const [roll, wrist] = instrument;
    const cr = Math.cos(roll);
    const sr = Math.sin(roll);
    const cb = Math.cos(wrist);
    const sb = Math.sin(wrist);
    const yl = lin2(cr, y, -sr, x);
    const xw = lin2(cb, z, sb, yl);
    const l = chain.inst.shaft_length;
    const w = chain.inst.wrist_length;
    out.push({
      x: xw,
      y: lin2(cb, yl, -sb, z),
      z: lin2(-cr, x, -sr, y),
      p: [p[0] + l * z[0] + w * xw[0], p[1] + l * z[1] + w * xw[1], p[2] + l * z[2] + w * xw[2]],
    });
  }
  return out;
}

/** T_0_V: the wrist frame turned by the yaw about y_W (shared.kinematics.trocar.instrument_pose_from_joints). */
export function instrumentPose(chain, q, instrument) {
  const W = frames(chain, q, instrument)[7];
  return turnAboutY(W, instrument[2]);
}

/** A frame turned about its own y axis by ``angle``: the yaw, or a finger's angle (yaw +- jaw / 2). */
export function turnAboutY(f, angle) {
  const c = Math.cos(angle);
  const s = Math.sin(angle);
  return { x: lin2(c, f.x, -s, f.z), y: f.y, z: lin2(s, f.x, c, f.z), p: f.p };
}

/** A frame as a 4 x 4 row list (the layout of the Python side and of the geometry's poses). */
export function matrix(f) {
  return [
    [f.x[0], f.y[0], f.z[0], f.p[0]],
    [f.x[1], f.y[1], f.z[1], f.p[1]],
    [f.x[2], f.y[2], f.z[2], f.p[2]],
    [0, 0, 0, 1],
  ];
}
