#!/usr/bin/env python3
"""A CALVIN-like PyBullet loop, the reference `kisgmm bench sim` is compared with.

What CALVIN's environment does per control step, on a desk of its size: the Panda (PyBullet's
own URDF, fixed base at CALVIN's base position, CALVIN's start pose) follows a scripted
end-effector velocity through PyBullet's IK and position control with the Panda's torque
limits; the desk's drawer (prismatic), button (prismatic) and door (revolute) are held by
velocity control toward zero with force 4, CALVIN's friction; physics at 240 Hz, 8 substeps
per 30 Hz control step, joint states read back every step, and with the camera on an 84x84
RGB-D wrist image from PyBullet's TinyRenderer (CALVIN's default renderer on a machine
without EGL) at 75 degrees, near 0.01 m, far 2 m. Episodes of 64 steps, reset between them.

Prints one JSON line: env steps per second with and without the camera, and without the IK
solve too (physics only; medians of the repeats), one thread. Needs pybullet (and numpy) on the Python path: `./dev bench` installs
them into the cache.
"""
import argparse
import json
import math
import statistics
import time

# Imported by `main` when a loop is timed (`--ratios` needs neither).
p = None
pybullet_data = None

CONTROL_HZ = 30.0
SUBSTEPS = 8
EPISODE_STEPS = 64
BASE = (-0.34, -0.46, 0.24)
START = (-1.2178, 1.0399, 2.1198, -2.3421, -0.8702, 1.6412, 0.5534)
TORQUE_NM = (87.0,) * 4 + (12.0,) * 3
EE_LINK = 11  # panda_grasptarget in pybullet_data's franka_panda/panda.urdf


def box(half, pos, mass=0.0, colour=(0.6, 0.4, 0.2, 1.0)):
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half)
    vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=colour)
    return p.createMultiBody(mass, col, vis, basePosition=pos)


def jointed(base_half, base_pos, link_half, link_offset, joint_type, axis):
    """A fixed body with one moving link (a drawer, a button, a door)."""
    base_col = p.createCollisionShape(p.GEOM_BOX, halfExtents=base_half)
    base_vis = p.createVisualShape(p.GEOM_BOX, halfExtents=base_half, rgbaColor=(0.5, 0.35, 0.2, 1))
    link_col = p.createCollisionShape(p.GEOM_BOX, halfExtents=link_half)
    link_vis = p.createVisualShape(p.GEOM_BOX, halfExtents=link_half, rgbaColor=(0.8, 0.8, 0.8, 1))
    body = p.createMultiBody(
        0.0,
        base_col,
        base_vis,
        basePosition=base_pos,
        linkMasses=[0.5],
        linkCollisionShapeIndices=[link_col],
        linkVisualShapeIndices=[link_vis],
        linkPositions=[link_offset],
        linkOrientations=[(0, 0, 0, 1)],
        linkInertialFramePositions=[(0, 0, 0)],
        linkInertialFrameOrientations=[(0, 0, 0, 1)],
        linkParentIndices=[0],
        linkJointTypes=[joint_type],
        linkJointAxis=[axis],
    )
    # CALVIN's friction on the desk's joints: velocity control toward 0 with force 4.
    p.setJointMotorControl2(body, 0, p.VELOCITY_CONTROL, targetVelocity=0.0, force=4.0)
    return body


def build():
    p.resetSimulation()
    p.setGravity(0, 0, -9.8)
    p.setTimeStep(1.0 / (CONTROL_HZ * SUBSTEPS))
    p.setAdditionalSearchPath(pybullet_data.getDataPath())
    p.loadURDF("plane.urdf")
    # The desk (CALVIN's about 0.88 x 0.36 x 0.65 m body under a top at 0.46 m).
    box((0.44, 0.18, 0.23), (0.0, 0.0, 0.23))
    box((0.5, 0.3, 0.01), (0.0, 0.05, 0.47))
    drawer = jointed((0.01, 0.01, 0.01), (0.1, -0.19, 0.32), (0.2, 0.15, 0.06), (0, 0.0, 0), p.JOINT_PRISMATIC, (0, 1, 0))
    button = jointed((0.03, 0.03, 0.005), (-0.28, -0.12, 0.485), (0.02, 0.02, 0.01), (0, 0, 0.015), p.JOINT_PRISMATIC, (0, 0, 1))
    door = jointed((0.01, 0.01, 0.01), (0.3, -0.15, 0.6), (0.15, 0.01, 0.1), (0.15, 0, 0), p.JOINT_REVOLUTE, (0, 0, 1))
    panda = p.loadURDF("franka_panda/panda.urdf", BASE, useFixedBase=True)
    return panda, (drawer, button, door)


def reset(panda):
    for j, q in enumerate(START):
        p.resetJointState(panda, j, q)
    for j in (9, 10):
        p.resetJointState(panda, j, 0.04)


def wrist_image(panda):
    pos, orn = p.getLinkState(panda, EE_LINK, computeForwardKinematics=True)[4:6]
    rot = p.getMatrixFromQuaternion(orn)
    forward = (rot[2], rot[5], rot[8])
    up = (-rot[0], -rot[3], -rot[6])
    eye = (pos[0] - 0.1 * forward[0], pos[1] - 0.1 * forward[1], pos[2] - 0.1 * forward[2])
    target = (eye[0] + forward[0], eye[1] + forward[1], eye[2] + forward[2])
    view = p.computeViewMatrix(eye, target, up)
    proj = p.computeProjectionMatrixFOV(75.0, 1.0, 0.01, 2.0)
    return p.getCameraImage(84, 84, view, proj, renderer=p.ER_TINY_RENDERER)


def run(panda, steps, camera, ik=True):
    """Times `steps` env steps (whole episodes of scripted motion); steps per second. Without
    `ik` the joint targets are the start pose's, so that physics alone is timed."""
    dt = 1.0 / CONTROL_HZ
    joints = list(range(7))
    t0 = time.perf_counter()
    done = 0
    while done < steps:
        reset(panda)
        # Forward kinematics of the pose just set (the cached link frame is the last step's).
        state = p.getLinkState(panda, EE_LINK, computeForwardKinematics=True)
        pos, orn = list(state[4]), state[5]
        for k in range(EPISODE_STEPS):
            # Toward the desk and back, as a drawer demo's approach and pull.
            s = 1.0 if k < EPISODE_STEPS // 2 else -1.0
            v = (0.05 * s, 0.08 * s, -0.06 * s)
            pos = [pos[i] + v[i] * dt for i in range(3)]
            q = p.calculateInverseKinematics(panda, EE_LINK, pos, orn, maxNumIterations=20) if ik else START
            p.setJointMotorControlArray(panda, joints, p.POSITION_CONTROL, targetPositions=q[:7], forces=TORQUE_NM)
            p.setJointMotorControlArray(panda, [9, 10], p.POSITION_CONTROL, targetPositions=[0.04, 0.04], forces=[20, 20])
            for _ in range(SUBSTEPS):
                p.stepSimulation()
            p.getJointStates(panda, joints)
            if camera:
                wrist_image(panda)
            done += 1
            if done >= steps:
                break
    return steps / (time.perf_counter() - t0)


def ratios(path):
    """One JSON line of kisgmm's env steps per second over this loop's, from the JSON lines
    of `kisgmm bench sim` and of this script run in turns (each pair one measurement; the
    medians of the pairs' ratios, so that a machine's drift between pairs cancels)."""
    with open(path) as f:
        lines = [json.loads(line) for line in f if line.strip().startswith("{")]
    sim = [d for d in lines if d.get("bench") == "sim"]
    ref = [d for d in lines if d.get("bench") == "pybullet_loop"]
    if not sim or len(sim) != len(ref):
        raise SystemExit(f"{path}: expected as many `kisgmm bench sim` lines as loop lines")
    pairs = list(zip(sim, ref))

    def ratio(ours, theirs):
        return statistics.median(s[f"env_steps_per_s_{ours}"] / r[f"pybullet_env_steps_per_s_{theirs}"] for s, r in pairs)

    print(
        json.dumps(
            {
                "bench": "sim_vs_pybullet",
                "pairs": len(pairs),
                "ratio_render": ratio("render", "render"),
                "ratio_norender": ratio("norender", "norender"),
                "ratio_norender_against_physics_only": ratio("norender", "physics_only"),
            }
        )
    )


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ratios", metavar="JSONL", help="only print the ratios of the pairs of JSON lines in this file")
    ap.add_argument("--steps", type=int, default=640, help="env steps timed per repeat without the camera")
    ap.add_argument("--render-steps", type=int, default=128, help="env steps timed per repeat with the camera")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    if min(args.steps, args.render_steps, args.repeats) < 1:
        ap.error("--steps, --render-steps and --repeats must be at least 1")
    if args.ratios:
        return ratios(args.ratios)
    global p, pybullet_data
    import pybullet as p
    import pybullet_data

    p.connect(p.DIRECT)
    panda, _ = build()
    norender = [run(panda, args.steps, False) for _ in range(args.repeats)]
    render = [run(panda, args.render_steps, True) for _ in range(args.repeats)]
    physics = [run(panda, args.steps, False, ik=False) for _ in range(args.repeats)]
    print(
        json.dumps(
            {
                "bench": "pybullet_loop",
                "pybullet_env_steps_per_s_norender": statistics.median(norender),
                "pybullet_env_steps_per_s_render": statistics.median(render),
                # Without the IK solve of each control step: the physics and joint reads only.
                "pybullet_env_steps_per_s_physics_only": statistics.median(physics),
                "steps": args.steps,
                "render_steps": args.render_steps,
                "repeats": args.repeats,
                "substeps": SUBSTEPS,
                "physics_hz": CONTROL_HZ * SUBSTEPS,
                "camera": "84x84 TinyRenderer",
                "pybullet_api_version": p.getAPIVersion(),
                "threads": 1,
            }
        )
    )


if __name__ == "__main__":
    main()
