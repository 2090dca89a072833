#!/usr/bin/env python3
"""Compare `mbfc robot eval`'s answers with Pinocchio's for the same states.

usage: pinocchio_check.py URDF TOOL_FRAME JOINTS STATES.jsonl EVAL.jsonl

JOINTS is the chain's joint names, comma-separated, in mbfc's order; every
other joint of the URDF is locked at its neutral position (0) with
pin.buildReducedModel, as mbfc locks joints off the chain. Continuous joints
have nq = 2 (cos, sin) in Pinocchio: the angle is converted.

Prints one JSON object: per quantity the worst relative error over entries
with |pinocchio| >= 1e-3, the worst absolute error, and the worst of
|a - b| / max(1e-9 |b|, 1e-12) ("ratio": at most 1 passes 1e-9 relative with
a 1e-12 absolute floor). Exit 3 if pinocchio or numpy is missing.
"""

import json
import sys

try:
    import numpy as np
    import pinocchio as pin
except ImportError as e:  # the tests' venv installs both (tests/requirements.txt)
    print(f"pinocchio_check.py: {e}", file=sys.stderr)
    sys.exit(3)

REL, FLOOR = 1e-9, 1e-12


def main():
    urdf, tool, joints, states_path, eval_path = sys.argv[1:6]
    chain = joints.split(",")
    full = pin.buildModelFromUrdf(urdf)
    lock = [
        i
        for i in range(1, full.njoints)
        if full.names[i] not in chain
    ]
    model = pin.buildReducedModel(full, lock, pin.neutral(full)) if lock else full
    names = [model.names[i] for i in range(1, model.njoints)]
    if names != chain:
        raise SystemExit(f"Pinocchio's chain {names} is not mbfc's {chain}")
    data = model.createData()
    fid = model.getFrameId(tool)
    if fid >= model.nframes:
        raise SystemExit(f"no frame {tool}")

    def to_pin_q(q):
        out = np.zeros(model.nq)
        for k in range(1, model.njoints):
            jm = model.joints[k]
            a = q[jm.idx_v]
            if jm.nq == 2:  # continuous: (cos, sin)
                out[jm.idx_q] = np.cos(a)
                out[jm.idx_q + 1] = np.sin(a)
            else:
                out[jm.idx_q] = a
        return out

    worst = {}

    def compare(key, ours, theirs, state):
        a = np.asarray(ours, dtype=float)
        b = np.asarray(theirs, dtype=float)
        if a.shape != b.shape:
            raise SystemExit(f"{key}: shape {a.shape} vs Pinocchio's {b.shape}")
        diff = np.abs(a - b)
        ratio = diff / np.maximum(REL * np.abs(b), FLOOR)
        big = np.abs(b) >= 1e-3
        rel = float(np.max(diff[big] / np.abs(b[big]))) if big.any() else 0.0
        w = worst.setdefault(key, {"max_rel": 0.0, "max_abs": 0.0, "ratio": 0.0, "worst_state": -1})
        w["max_rel"] = max(w["max_rel"], rel)
        w["max_abs"] = max(w["max_abs"], float(diff.max()))
        r = float(ratio.max())
        if r > w["ratio"]:
            w["ratio"] = r
            w["worst_state"] = state

    n = 0
    with open(states_path) as fs, open(eval_path) as fe:
        for k, (sl, el) in enumerate(zip(fs, fe)):
            s = json.loads(sl)
            e = json.loads(el)
            q = to_pin_q(s["q"])
            v = np.array(s["qd"], dtype=float)
            a = np.array(s["qdd"], dtype=float)
            m = pin.crba(model, data, q)
            m = np.triu(m) + np.triu(m, 1).T
            g = pin.computeGeneralizedGravity(model, data, q).copy()
            cqd = pin.rnea(model, data, q, v, np.zeros(model.nv)) - g
            tau = pin.rnea(model, data, q, v, a).copy()
            c = pin.computeCoriolisMatrix(model, data, q, v).copy()
            pin.computeJointJacobians(model, data, q)
            pin.updateFramePlacements(model, data)
            j6 = pin.getFrameJacobian(model, data, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            x = data.oMf[fid].translation.copy()
            pin.computeJointJacobiansTimeVariation(model, data, q, v)
            jd6 = pin.getFrameJacobianTimeVariation(
                model, data, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
            )
            compare("M", e["M"], m, k)
            compare("c", e["c"], cqd, k)
            compare("g", e["g"], g, k)
            compare("tau", e["tau"], tau, k)
            compare("J", e["J"], j6[:3], k)
            compare("Jw", e["Jw"], j6[3:], k)
            compare("x", e["x"], x, k)
            compare("C", e["C"], c, k)
            compare("Jdot", e["Jdot"], jd6[:3], k)
            n += 1
    print(json.dumps({"states": n, "joints": names, "nq": model.nq, "nv": model.nv, "errors": worst}))


if __name__ == "__main__":
    main()
