"""Ground contact: four compliant feet on the rim, with smoothed Coulomb friction.

The ground is the plane down = 0 of the NED frame (home altitude). Each foot at body position
(+-R, 0, z_f), (0, +-R, z_f) presses with k d + c d' (never pulling) when it is d below the
ground, and is pulled back horizontally by mu N along its sliding direction (smoothed below
5 cm/s). Forces are built in NED and returned in body axes with their moments.
"""

import math

from numba import njit

from plant.params import P_CG, P_FOOT_R, P_FOOT_Z, P_KG, P_MU

_V_SMOOTH = 0.05  # m/s


@njit(cache=True, error_model="numpy", inline="always")
def ground_contact(pd, r, vb0, vb1, vb2, pr, qr, rr, p):
    """Contact forces (N) and moments (N m) in body axes.

    ``pd``: down position of the c.g. (m); ``r``: 9-tuple R body->NED; ``vb*``: body velocity
    (m/s); ``pr, qr, rr``: body rates (rad/s).
    """
    fx = fy = fz = mx = my = mz = 0.0
    rad = p[P_FOOT_R]
    zf = p[P_FOOT_Z]
    # quick reject: no foot can touch
    if pd + rad + zf < 0.0:
        return fx, fy, fz, mx, my, mz
    for i in range(4):
        bx = rad if i == 0 else (-rad if i == 1 else 0.0)
        by = rad if i == 2 else (-rad if i == 3 else 0.0)
        bz = zf
        depth = pd + r[6] * bx + r[7] * by + r[8] * bz
        if depth <= 0.0:
            continue
        # foot velocity in body axes, then NED
        ux = vb0 + qr * bz - rr * by
        uy = vb1 + rr * bx - pr * bz
        uz = vb2 + pr * by - qr * bx
        vn = r[0] * ux + r[1] * uy + r[2] * uz
        ve = r[3] * ux + r[4] * uy + r[5] * uz
        vd = r[6] * ux + r[7] * uy + r[8] * uz
        normal = p[P_KG] * depth + p[P_CG] * vd
        if normal <= 0.0:
            continue
        speed = math.sqrt(vn * vn + ve * ve + _V_SMOOTH * _V_SMOOTH)
        fn = -p[P_MU] * normal * vn / speed
        fe = -p[P_MU] * normal * ve / speed
        fdn = -normal
        # to body axes: R^T f
        gx = r[0] * fn + r[3] * fe + r[6] * fdn
        gy = r[1] * fn + r[4] * fe + r[7] * fdn
        gz = r[2] * fn + r[5] * fe + r[8] * fdn
        fx += gx
        fy += gy
        fz += gz
        mx += by * gz - bz * gy
        my += bz * gx - bx * gz
        mz += bx * gy - by * gx
    return fx, fy, fz, mx, my, mz
