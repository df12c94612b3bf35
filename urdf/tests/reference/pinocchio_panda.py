"""Writes tests/reference/pinocchio_panda.rs: Pinocchio's reduced Panda
(both fingers locked at 0.02 m, like phic_urdf::panda::load) at three states.

Run from urdf/ with Pinocchio installed (`pip install pin==4.1.0`):
    python3 tests/reference/pinocchio_panda.py > tests/reference/pinocchio_panda.rs
"""
import os
PANDA = os.path.join(os.path.dirname(__file__), "..", "..", "data", "panda.urdf")
import numpy as np, pinocchio as pin
m = pin.buildModelFromUrdf(PANDA)
qfull = pin.neutral(m)
ids = [m.getJointId('panda_finger_joint1'), m.getJointId('panda_finger_joint2')]
for i in ids: qfull[m.joints[i].idx_q] = 0.02
r = pin.buildReducedModel(m, ids, qfull)
d = r.createData()
r.gravity = pin.Motion(np.array([0,0,-9.81]), np.zeros(3))
states = [
  ([0.3,-0.5,0.2,-2.0,0.4,1.5,-0.6],[0.5,-0.3,0.8,0.2,-1.0,0.7,1.1]),
  ([-1.1,0.7,-0.4,-1.2,1.9,2.4,2.0],[-0.2,0.9,-0.5,1.3,0.4,-0.8,0.6]),
  ([2.5,1.2,-2.1,-0.3,-2.6,0.1,-2.7],[1.5,-1.2,0.3,-0.9,2.0,-1.7,0.4]),
]
f = lambda x: repr(float(x))
vec = lambda v: "[" + ", ".join(f(x) for x in v) + "]"
mat = lambda M: "[" + ", ".join(vec(row) for row in M) + "]"
out = []
for q,v in states:
    q=np.array(q); v=np.array(v)
    M = pin.crba(r,d,q); M = np.triu(M)+np.triu(M,1).T
    C = pin.computeCoriolisMatrix(r,d,q,v)
    g = pin.computeGeneralizedGravity(r,d,q)
    pin.forwardKinematics(r,d,q); pin.updateFramePlacements(r,d)
    hand = d.oMf[r.getFrameId('panda_hand')]
    elbow = d.oMf[r.getFrameId('panda_link4')]
    J = pin.getFrameJacobian(r,d,r.getFrameId('panda_hand'),pin.LOCAL_WORLD_ALIGNED)
    out.append(f"""    Reference {{
        q: {vec(q)},
        qd: {vec(v)},
        mass: {mat(M)},
        coriolis: {mat(C)},
        gravity: {vec(g)},
        hand_position: {vec(hand.translation)},
        hand_rotation: {mat(hand.rotation)},
        elbow_position: {vec(elbow.translation)},
        hand_jacobian: {mat(J)},
    }},""")
print(f"// Generated with Pinocchio {pin.__version__} (PyPI `pin`), see the module docs.")
print("const REFERENCES: [Reference; %d] = [" % len(states))
print("\n".join(out))
print("];")
