"""Reference trajectories for the simulator tests, from gymnasium and MuJoCo themselves.

Not part of the build or CI: run by hand (needs `pip install gymnasium mujoco`) when a
test's pinned values have to be regenerated, and paste the printed numbers into the test.

    python3 tools/gym_reference.py cartpole
    python3 tools/gym_reference.py pendulum
"""
import sys


def cartpole():
    from gymnasium.envs.classic_control.cartpole import CartPoleEnv

    env = CartPoleEnv()
    env.reset(seed=0)
    # gymnasium's state is a tuple of Python floats after the first step; start from one.
    env.state = (0.01, 0.06, -0.02, -0.23)
    for force in [3.5, -10.0, 7.25, 0.0, -2.5]:
        # Action 1 applies +force_mag: setting force_mag runs gymnasium's own step()
        # with any continuous force.
        env.force_mag = force
        env.step(1)
        print([repr(float(v)) for v in env.state])


def pendulum():
    import os

    import gymnasium
    import mujoco

    # The model file InvertedPendulum-v5 loads; stepping it as its step() does (ctrl set,
    # then frame_skip = 2 calls of mj_step) avoids the rendering imports of the wrapper.
    xml = os.path.join(os.path.dirname(gymnasium.__file__), "envs/mujoco/assets/inverted_pendulum.xml")
    m = mujoco.MjModel.from_xml_path(xml)
    d = mujoco.MjData(m)
    frame_skip = 2
    print("body_mass", list(m.body_mass))
    print("body_inertia", [list(r) for r in m.body_inertia])
    print("body_ipos", [list(r) for r in m.body_ipos])
    print("dof_damping", list(m.dof_damping), "timestep", m.opt.timestep, "frame_skip", frame_skip)
    cases = {
        "free": ([0.1, 0.05], [-0.2, 0.3], [0.5, -1.2, 3.0, 0.0, -2.0, 1.5]),
        "limit": ([0.95, 0.0], [0.8, 0.0], [3.0, 3.0, 3.0, 0.0, 0.0, 0.0]),
        "hinge": ([0.0, 1.4], [0.0, 3.0], [0.0, 0.0, -3.0, 0.0, 0.0, 0.0]),
    }
    for name, (qpos, qvel, actions) in cases.items():
        mujoco.mj_resetData(m, d)
        d.qpos[:] = qpos
        d.qvel[:] = qvel
        mujoco.mj_forward(m, d)
        print(name)
        for a in actions:
            d.ctrl[:] = [a]
            for _ in range(frame_skip):
                mujoco.mj_step(m, d)
            print([repr(float(v)) for v in [*d.qpos, *d.qvel]])


{"cartpole": cartpole, "pendulum": pendulum}[sys.argv[1]]()
