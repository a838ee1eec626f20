"""Watch the drone: python -m tools.watch --viewer | --gif FILE | --coverage [--out DIR]

--viewer flies a controller in MuJoCo's interactive viewer, in real time, episode after
episode; --gif writes one flight from the chase camera (needs an OpenGL context, e.g.
MUJOCO_GL=egl); --coverage draws the rays of both sensor layouts near a corner (the
analogue of Fig. 3c, 3d). The controller is the agent of --run or --checkpoint (default:
runs/latest, else the shipped policy), or --controller pd / random.
"""
import argparse
import os
import sys
import time
import warnings

import numpy as np

import runs

if __name__ == "__main__":
    runs.start("tools.watch")   # before mujoco loads: a bad MUJOCO_GL is one line
import mujoco  # noqa: E402

import env as quadenv  # noqa: E402
import evaluate  # noqa: E402
import figures  # noqa: E402
from real_room import sensors  # noqa: E402
from real_room import world as quadworld  # noqa: E402
from real_room.train import env_of  # noqa: E402

# the viewer's camera tracks the drone from 5 m away and 30 deg above: the floor and walls behind it
VIEWER_CAMERA = {"distance": 5.0, "elevation": -30.0, "azimuth": 135.0}   # m, deg, deg
COVERAGE_POSE = {"pos": [3.3, 3.6, 3.0], "vel": [0, 0, 0], "angvel": [0, 0, 0],
                 "quat": quadenv.yaw_quat(0.35)}   # near the corner x = y = 4.5, yawed 20 deg


def ray_label(sensor):
    """A short name of a rangefinder for the figure: rf_edge_px -> +x, rf_arm1_l -> 1l."""
    name = sensor.removeprefix("rf_")
    return {"edge_px": "+x", "edge_nx": "-x", "edge_py": "+y", "edge_ny": "-y"}.get(
        name, name.replace("arm", "").replace("_", ""))


def draw_drone(ax, model, data):
    """The drone seen from above, to scale: plate, arms and rotors."""
    from matplotlib.patches import Circle
    plate = model.geom("plate").id
    R, c, (hx, hy, _) = data.geom_xmat[plate].reshape(3, 3), data.geom_xpos[plate], model.geom_size[plate]
    corners = np.array([c + R @ [sx * hx, sy * hy, 0] for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1), (1, 1))])
    ax.fill(corners[:, 0], corners[:, 1], color="0.2", zorder=3)
    for k in range(1, 5):
        rotor = data.geom_xpos[model.geom(f"rotor{k}").id]
        ax.plot([c[0], rotor[0]], [c[1], rotor[1]], color="0.2", lw=1.5, zorder=3)
        radius = model.geom_size[model.geom(f"rotor{k}").id][0]
        ax.add_patch(Circle(rotor[:2], radius, color="tab:gray", alpha=0.8, zorder=3))


def save_coverage_figure(out):
    """Fig. 3c/3d analogue: the rays of layouts A and B from a pose near a corner, from above."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(11, 5.6), layout="constrained")
    for ax, layout in zip(axes, ("a", "b")):
        e = quadenv.QuadEnv(layout=layout)
        _, info = e.reset(seed=0, options=COVERAGE_POSE)
        m, d = e.model, e.data
        for name, reading in zip(quadenv.LAYOUTS[layout], info["ranges"]):
            site = m.site(name).id
            p, u = d.site_xpos[site], d.site_xmat[site].reshape(3, 3)[:, 2]   # ray along site z
            if abs(u[2]) > 0.5:
                continue                                    # up and down: not in a top view
            q = p + reading * u
            ax.plot([p[0], q[0]], [p[1], q[1]], color="tab:red" if reading < 1 else "tab:blue", lw=1)
            ax.plot(*q[:2], "k.", ms=3)
            ax.annotate(ray_label(name), q[:2] + 0.13 * u[:2], fontsize=8, ha="center", va="center")
        draw_drone(ax, m, d)
        ax.axvline(4.5, color="k", lw=3), ax.axhline(4.5, color="k", lw=3)
        ax.set(xlim=(0.1, 4.75), ylim=(0.4, 4.75), aspect="equal", xlabel="x (m)", ylabel="y (m)",
               title=f"layout {layout.upper()}: {e.n_ranges} rangefinders, {e.n_ranges - 2} in this view")
    handles = [plt.Line2D([], [], color="tab:red"), plt.Line2D([], [], color="tab:blue")]
    fig.legend(handles, ["ray reads under 1 m (eq. (8) scores -14)", "ray reads 1 to 3 m (3: nothing within reach)"],
               loc="outside lower center", ncol=2, frameon=False)
    x, y, _ = COVERAGE_POSE["pos"]
    fig.suptitle(f"Coverage near a corner (cf. Fig. 3c, 3d), from above\nwalls at x, y = "
                 f"{quadenv.ROOM_HALF_WIDTH:g} m, the drone {quadenv.ROOM_HALF_WIDTH - x:.1f} m and "
                 f"{quadenv.ROOM_HALF_WIDTH - y:.1f} m from them (up and down rays not shown)", fontsize=11)
    path = figures.savefig(fig, out, "coverage.png")
    plt.close(fig)
    return path


def open_renderer(model, height, width):
    """mujoco.Renderer for an offscreen image; one line and status 2 if no OpenGL context can
    be made here (glfw without a display makes a window context but no MuJoCo one)."""
    try:
        with warnings.catch_warnings():   # glfw warns about the missing display before failing
            warnings.simplefilter("ignore")
            return mujoco.Renderer(model, height, width)
    except Exception as e:   # no OpenGL here: say so in one line
        runs.fail(f"--gif needs an OpenGL context (try MUJOCO_GL=egl or osmesa): {type(e).__name__}")


def draw_rays(scene, env, ranges):
    """Each rangefinder's ray into the scene, from its site to what it hits (ranges (n,) m, the
    truth): red under 1 m (eq. (8)'s -14), green nearer than its 3 m cut-off, grey beyond."""
    for name, d in zip(quadenv.LAYOUTS[env.layout], ranges):
        site = env.model.site(name).id
        start, way = env.data.site_xpos[site], env.data.site_xmat[site].reshape(3, 3)[:, 2]
        if scene.ngeom >= scene.maxgeom:
            return
        color = [0.9, 0.1, 0.1, 1] if d < 1.0 else [0.1, 0.8, 0.2, 1] if d < evaluate.SEEN else [0.6, 0.6, 0.6, 0.4]
        geom = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_LINE, np.zeros(3), np.zeros(3), np.zeros(9),
                            np.array(color, np.float32))
        mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_LINE, 3.0, start, start + d * way)
        geom.rgba[:] = color
        scene.ngeom += 1


def save_gif(make, env, seed, options, path, fps=25, pilot=None):
    """A GIF of one flight from the chase camera, the rays drawn; pilot(t, env): the commands of a
    scripted pilot (commanded flight). Needs an OpenGL context (MUJOCO_GL=egl)."""
    from PIL import Image
    renderer = open_renderer(env.model, 240, 320)
    own_rays = mujoco.MjvOption()
    own_rays.flags[mujoco.mjtVisFlag.mjVIS_RANGEFINDER] = 0       # drawn by draw_rays, coloured
    controller, (obs, info) = make(seed), env.reset(seed=seed, options=options)
    frames, every = [], max(1, round(1 / (fps * env.dt)))
    for k in range(10**9):
        if pilot:
            pilot(k * env.dt, env)
        obs, _, terminated, truncated, info = env.step(controller(obs))
        if k % every == 0:
            renderer.update_scene(env.data, camera="chase", scene_option=own_rays)
            draw_rays(renderer.scene, env, info["ranges"])
            frames.append(Image.fromarray(renderer.render()))
        if terminated or truncated or (pilot and k * env.dt >= PILOT_SECONDS):
            break
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=1000 // fps, loop=0)
    return path


# the GIF's scripted pilot of commanded flight: at the +x wall, then back at a pillar behind the start
PILOT_START = {"pos": [1.0, 0.0, 2.5], "vel": [0, 0, 0], "angvel": [0, 0, 0], "quat": [1.0, 0, 0, 0], "pilot": "none"}
PILLAR = [-2.2, 0.0]      # m: the pillar the pilot flies back at
PILOT_SECONDS = 14.0


def wall_then_pillar(t, env):
    """1 m/s at the +x wall for 6 s, then 1 m/s back at the pillar (heading +x: forward is +x)."""
    env.set_command([1.0, 0.0, 0.0] if t < 6.0 else [-1.0, 0.0, 0.0])


# the viewer's keyboard pilot of commanded flight (GLFW key codes): arrows forward, back, left,
# right; Page Up and Page Down up and down; space lets go of the stick
KEYS = {265: (0.5, 0, 0), 264: (-0.5, 0, 0), 263: (0, 0.5, 0), 262: (0, -0.5, 0), 266: (0, 0, 0.25),
        267: (0, 0, -0.25)}
STOP = 32


def keyboard_pilot(env):
    """key_callback(keycode) for MuJoCo's viewer: each arrow or page key moves the stick one step,
    within the command's limits; space lets go. The command holds until the next key."""
    def press(keycode):
        if keycode == STOP:
            env.set_command([0.0, 0.0, 0.0])
        elif keycode in KEYS:
            command = env.command + KEYS[keycode]
            across, up = sensors.COMMAND_LIMIT
            command[:2] *= min(1.0, across / max(1e-9, np.hypot(*command[:2])))
            command[2] = np.clip(command[2], -up, up)
            env.set_command(command)
    return press


def play_in_viewer(make, env, scenario, name):
    """Fly episode after episode in MuJoCo's interactive viewer, in real time: the camera
    follows the drone (the mouse still turns and zooms it), the rangefinder rays are drawn,
    and MuJoCo's side panels start hidden (Tab and Shift+Tab show them). A commanded-flight
    policy flies the keyboard's command (keyboard_pilot)."""
    import mujoco.viewer
    piloted = hasattr(env, "set_command")
    print(f"viewer: {name} controller, {scenario} starts; close the window to stop")
    if piloted:
        print("pilot: arrows forward, back, left, right (0.5 m/s a press), Page Up / Page Down up and "
              "down, space to let go")
    with mujoco.viewer.launch_passive(env.model, env.data, show_left_ui=False, show_right_ui=False,
                                      key_callback=keyboard_pilot(env) if piloted else None) as view:
        view.opt.flags[mujoco.mjtVisFlag.mjVIS_RANGEFINDER] = 1
        view.cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
        view.cam.trackbodyid = env.model.body("quad").id
        for key, value in VIEWER_CAMERA.items():
            setattr(view.cam, key, value)
        episode = 0
        while view.is_running():
            seed = (evaluate.TEST_SEEDS if scenario == "test" else evaluate.WALL_SEEDS) + episode
            controller = make(seed)
            options = evaluate.start_options(scenario, seed)
            obs, _ = env.reset(seed=seed, options=dict(options, pilot="none") if piloted else options)
            start, done, terminated = time.perf_counter(), False, False
            while view.is_running() and not done:
                # step until the flight catches up with the clock, then show it: real time
                # however slowly the window draws
                while not done and env.t * env.dt <= time.perf_counter() - start:
                    obs, _, terminated, truncated, _ = env.step(controller(obs))
                    done = terminated or truncated
                caption = f"{name}, {figures.SCENARIO_TITLES[scenario]}\nseed {seed}, t = {env.t * env.dt:.1f} s"
                if piloted:
                    caption += "\ncommand (forward, left, up) " + ", ".join(f"{c:+.2f}" for c in env.command) + " m/s"
                view.set_texts((None, None, caption + (", crashed" if terminated else ""), None))
                view.sync()
                time.sleep(max(0.0, start + env.t * env.dt - time.perf_counter()))
            time.sleep(1.0 if terminated else 0.0)      # a moment to see the crash
            episode += 1
    return 0


def controller_and_env(args):
    """(factory(seed) -> controller, env, name) of --controller: the agent, the PD or random."""
    if args.controller == "agent":
        path, _ = evaluate.find_checkpoint(args.checkpoint, args.run, evaluate.PRETRAINED)
        agent = evaluate.load_agent(path, env_of)
        print(f"agent: {path}")
        return (lambda seed: evaluate.agent_controller(agent)), env_of(agent.env_kwargs), "agent"
    return (evaluate.baseline_factory(args.controller), quadenv.QuadEnv(),
            args.controller)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    p.error = runs.fail
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--viewer", action="store_true", help="fly live in MuJoCo's viewer (needs a display)")
    what.add_argument("--gif", help="write a GIF of the first episode here (needs MUJOCO_GL=egl or osmesa)")
    what.add_argument("--coverage", action="store_true", help="draw coverage.png: the rays of both layouts")
    p.add_argument("--run", help="run folder (default: runs/latest, else the shipped policy)")
    p.add_argument("--checkpoint", help="a checkpoint file instead of a run")
    p.add_argument("--controller", default="agent", choices=evaluate.CONTROLLERS, help="who flies (default agent)")
    p.add_argument("--scenario", default="test", choices=evaluate.EPISODES,
                   help="test: Table III starts; wall: 1.5 m from a wall at 1 m/s")
    p.add_argument("--out", default=".", help="folder for coverage.png (default: here)")
    args = p.parse_args(argv)
    if args.viewer and not evaluate.has_display():     # found before any work, not after it
        runs.fail("--viewer needs a display, and none was found (DISPLAY is not set)")
    if args.gif:
        open_renderer(mujoco.MjModel.from_xml_string("<mujoco/>"), 8, 8).close()
    return args


def main(argv=None):
    try:
        args = parse_args(argv)
        if args.coverage:
            os.makedirs(args.out, exist_ok=True)
            print(f"wrote {save_coverage_figure(args.out)}")
            return 0
        make, env, name = controller_and_env(args)
        if args.viewer:
            return play_in_viewer(make, env, args.scenario, name)
        seed = evaluate.TEST_SEEDS if args.scenario == "test" else evaluate.WALL_SEEDS
        if hasattr(env, "set_command"):   # commanded flight: the scripted pilot, at a wall and at a pillar
            env = env_of(env.kwargs(), quadworld.World({"pillars": 1, "pillar_radius": 0.2}))
            env.world.pinned = [PILLAR]
            path = save_gif(make, env, seed, PILOT_START, args.gif, pilot=wall_then_pillar)
            print(f"wrote {path} ({name}: a pilot at the +x wall, then back at a pillar; rays red under 1 m)")
            return 0
        path = save_gif(make, env, seed, evaluate.start_options(args.scenario, seed), args.gif)
        print(f"wrote {path} ({name}, first {args.scenario} episode)")
        return 0
    except runs.BadInput as e:
        return runs.report_bad_input("tools.watch", e)


if __name__ == "__main__":
    sys.exit(main())
