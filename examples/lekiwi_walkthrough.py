"""LeKiwi walk-through, without the hardware: one camera frame -> ReferTrack -> pure pursuit -> LeKiwi's 9 keys.

On the robot the same three lines run in the loop of ``LeKiwiClient`` (``lerobot.robots.lekiwi``), whose ``front``
camera frame arrives in ``get_observation()`` and whose ``send_action`` takes the dict printed here:

    vel = from_lekiwi_state(obs)                                       # the base's measured velocity
    reply = client.step(obs["front"], velocity=[vel[k] for k in ACTION_NAMES])   # refertrack-serve, on the GPU
    cmd = pure_pursuit(np.array(reply["waypoints"]), PursuitConfig(holonomic=True, max_vx=0.3, max_vy=0.3))
    robot.send_action(to_lekiwi_action(dict(zip(ACTION_NAMES, cmd)), arm_hold=last_arm_positions))

Here the server runs in this process and the frame is a photograph (``--image``) or a simulator render.

    python examples/lekiwi_walkthrough.py --policy-path outputs/train/.../pretrained_model --image photo.jpg
"""

from __future__ import annotations

import argparse
import json

import cv2
import numpy as np

from lerobot_refertrack import schema
from lerobot_refertrack.robot.lekiwi import LEKIWI_ARM_KEYS, LeKiwiMapping, from_lekiwi_state, to_lekiwi_action
from lerobot_refertrack.serve.client import RefertrackClient
from lerobot_refertrack.serve.pure_pursuit import PursuitConfig, pure_pursuit
from lerobot_refertrack.serve.runtime import Runtime
from lerobot_refertrack.serve.server import ServeConfig, Server, ServerThread


def sim_frame(size: int = 128) -> np.ndarray:
    import gymnasium as gym

    import lerobot_refertrack.sim  # noqa: F401
    from lerobot_refertrack.sim import GYM_NAMESPACE

    env = gym.make(f"{GYM_NAMESPACE}/DT", image_size=size, suite="val", render_mode=None)
    obs, _ = env.reset(seed=0)
    env.close()
    return obs["pixels"]["front"]


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy-path", required=True)
    ap.add_argument("--detector", default="checkpoint")
    ap.add_argument("--image", help="a photograph (JPEG/PNG); default: a simulator render")
    ap.add_argument("--instruction", default="Follow the person in the white shirt.")
    a = ap.parse_args(argv)
    if a.image:
        bgr = cv2.imread(a.image)
        if bgr is None:
            ap.error(f"--image {a.image!r} is not a readable image")
        frame = bgr[..., ::-1].copy()
    else:
        frame = sim_frame()
    arm_hold = dict.fromkeys(LEKIWI_ARM_KEYS, 0.0)  # on LeKiwi: the arm's .pos values of the last observation
    base = from_lekiwi_state({"x.vel": 0.0, "y.vel": 0.0, "theta.vel": 0.0})  # on LeKiwi: get_observation()'s
    pursuit = PursuitConfig(holonomic=True, max_vx=0.3, max_vy=0.3, max_wz=np.radians(90))  # LeKiwi's "fast"
    with ServerThread(Server(Runtime(a.policy_path, a.detector), ServeConfig(port=0))) as st:
        with RefertrackClient(st.url) as cli:
            cli.reset(a.instruction)
            reply = cli.step(frame, velocity=[base[k] for k in schema.ACTION_NAMES])
    cmd = pure_pursuit(np.array(reply["waypoints"]), pursuit)
    action = to_lekiwi_action(dict(zip(schema.ACTION_NAMES, cmd.tolist())), arm_hold, LeKiwiMapping())
    print(f"referred slot {reply['slot']} (track {reply['track_id']}) of {reply['num_detections']} detections")
    print("LeKiwi action:", json.dumps(action))
    return action


if __name__ == "__main__":
    main()
