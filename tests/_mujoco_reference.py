"""C MuJoCo (float64) as the reference of the arm kinematics tests: any model's sites, and the
shipped arms with their base moved to one test pose inside the model itself."""

# pyright: reportAttributeAccessIssue=false
# (mujoco's compiled bindings ship no stubs)

import mujoco
import numpy as np

from vger_jax.arm import MODELS
from vger_jax.arm.model import EE_SITE, MODELS_DIR, SPHERE_PREFIX

BASE_POSITION = np.array([0.3, -0.2, 0.1])
BASE_QUAT = np.array([0.9, 0.1, -0.2, 0.35]) / np.linalg.norm([0.9, 0.1, -0.2, 0.35])


def c_mujoco_sites(m, q, sites):
    """C MuJoCo (mj_kinematics, mj_comPos, mj_jacSite; float64): positions (P, 3), Jacobians (P, 3, nv)."""
    d = mujoco.MjData(m)
    d.qpos[:] = q
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    positions, jacobians = [], []
    for s in sites:
        jac = np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, d, jac, None, s)
        positions.append(d.site_xpos[s].copy())
        jacobians.append(jac)
    return np.array(positions), np.array(jacobians)


def shipped_reference(name, q):
    """C MuJoCo positions (P, 3) and Jacobians (P, 3, n) of shipped arm ``name``'s link spheres
    then its end effector, the base at (BASE_POSITION, BASE_QUAT)."""
    m = mujoco.MjModel.from_xml_path(str(MODELS_DIR / MODELS[name]))
    base = m.body("base").id
    m.body_pos[base] = BASE_POSITION
    m.body_quat[base] = BASE_QUAT
    sites = [i for i in range(m.nsite) if m.site(i).name.startswith(SPHERE_PREFIX)] + [m.site(EE_SITE).id]
    return c_mujoco_sites(m, q, sites)
