"""Drive RealTimeController the way a ROS 2 node's timer callback would, without ROS.

A ROS 2 node (rclpy) for this controller would look like::

    class FtcNode(Node):
        def __init__(self):
            super().__init__("wmr_ftc_controller")
            self.ctrl = wmr_ftc.RealTimeController(wmr_ftc.load_scenario("mission.toml"),
                                                   policy=SafetyPolicy(u_max=20.0))
            # pose: nav_msgs/msg/Odometry on /odom (or geometry_msgs/PoseStamped from localisation)
            self.create_subscription(Odometry, "/odom", self.on_odom, 10)
            # wheel speeds: sensor_msgs/msg/JointState on /joint_states
            self.create_subscription(JointState, "/joint_states", self.on_joints, 10)
            # torques: std_msgs/msg/Float64MultiArray on /wheel_effort_controller/commands
            # (ros2_control's forward_command_controller for effort interfaces, joint order
            # [right_wheel_joint, left_wheel_joint]); or two std_msgs/Float64 topics
            self.pub = self.create_publisher(Float64MultiArray, "/wheel_effort_controller/commands", 10)
            self.t0 = self.get_clock().now().nanoseconds * 1e-9
            self.ctrl.reset(self.t0)
            self.create_timer(1.0 / RATE_HZ, self.on_timer)

        def on_odom(self, msg):      # the callbacks only store the latest sample
            p, q = msg.pose.pose.position, msg.pose.pose.orientation
            self.pose = (p.x, p.y, math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y**2 + q.z**2)))

        def on_joints(self, msg):
            i_r, i_l = msg.name.index("right_wheel_joint"), msg.name.index("left_wheel_joint")
            self.wheels = (msg.velocity[i_r], msg.velocity[i_l])

        def on_timer(self):
            t = self.get_clock().now().nanoseconds * 1e-9
            u_right, u_left = self.ctrl.step(t, self.pose, self.wheels)
            self.pub.publish(Float64MultiArray(data=[u_right, u_left]))

Here the same three callbacks run in a plain loop against the simulated plant
(:func:`wmr_ftc.laws.plant_rhs_into`, RK4 between timer ticks, the paper's faults acting on
the torques), with noisy "sensor messages". The torque sent is the controller's output u
(the faults are unknown to the robot; the actuators deliver P(t) u). Short horizon: a few
seconds of wall time. Writes only ``ros2_style_loop.png`` into ``--out`` (default: the
current directory).

Run:  python examples/ros2_style_loop.py [--out DIR] [--rate 200] [--horizon 5]
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np

import wmr_ftc
from wmr_ftc import laws
from wmr_ftc.realtime import SafetyPolicy


class SimulatedRobot:
    """The plant of the scenario, advanced by RK4 with the last torque command held."""

    def __init__(self, scenario: wmr_ftc.Scenario, seed: int = 0) -> None:
        self.params = np.array(scenario.encode())
        self.state = scenario.initial.as_array()
        self.t = 0.0
        self.rng = np.random.default_rng(seed)
        self._k = np.empty((4, 5))

    def advance(self, dt: float, u: tuple[float, float], substeps: int = 5) -> None:
        h = dt / substeps
        for _ in range(substeps):
            y, t, k = self.state, self.t, self._k
            laws.plant_rhs_into(self.params, t, y, u[0], u[1], k[0])
            laws.plant_rhs_into(self.params, t + h / 2, y + h / 2 * k[0], u[0], u[1], k[1])
            laws.plant_rhs_into(self.params, t + h / 2, y + h / 2 * k[1], u[0], u[1], k[2])
            laws.plant_rhs_into(self.params, t + h, y + h * k[2], u[0], u[1], k[3])
            self.state = y + h / 6 * (k[0] + 2 * k[1] + 2 * k[2] + k[3])
            self.t += h

    # --- what the sensor drivers would publish
    def odometry(self) -> dict:
        """nav_msgs/Odometry, reduced to x, y and the yaw (a quaternion on the wire)."""
        x, y, th = self.state[:3] + self.rng.normal(0.0, [1e-6, 1e-6, 1e-5])
        return {"pose": {"position": {"x": x, "y": y}, "yaw": th}}

    def joint_states(self) -> dict:
        """sensor_msgs/JointState: name[] and velocity[] (rad/s)."""
        v = self.state[3:] + self.rng.normal(0.0, 1e-3, 2)
        return {"name": ["left_wheel_joint", "right_wheel_joint"], "velocity": [v[1], v[0]]}


class FtcNodeWithoutRos:
    """The node's three callbacks, no rclpy."""

    def __init__(self, scenario: wmr_ftc.Scenario, clock_start: float) -> None:
        self.ctrl = wmr_ftc.RealTimeController(scenario, policy=SafetyPolicy(u_max=200.0))
        self.ctrl.reset(clock_start)          # the node's clock at the mission's t = 0
        self.pose = (scenario.initial.x, scenario.initial.y, scenario.initial.theta)
        self.wheels = (scenario.initial.v1, scenario.initial.v2)
        self.published: list[tuple[float, float, float]] = []

    def on_odom(self, msg: dict) -> None:
        p = msg["pose"]["position"]
        self.pose = (p["x"], p["y"], msg["pose"]["yaw"])

    def on_joints(self, msg: dict) -> None:
        i_r, i_l = msg["name"].index("right_wheel_joint"), msg["name"].index("left_wheel_joint")
        self.wheels = (msg["velocity"][i_r], msg["velocity"][i_l])

    def on_timer(self, now: float) -> tuple[float, float]:
        u_right, u_left = self.ctrl.step(now, self.pose, self.wheels)
        # publish: Float64MultiArray(data=[u_right, u_left])
        self.published.append((now, u_right, u_left))
        return u_right, u_left


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=".", help="directory for the figure (default: cwd)")
    ap.add_argument("--rate", type=float, default=200.0, help="timer rate, Hz")
    ap.add_argument("--horizon", type=float, default=5.0, help="simulated seconds")
    args = ap.parse_args(argv)

    scenario = wmr_ftc.paper_scenario("mixed_gain", horizon=args.horizon)
    robot = SimulatedRobot(scenario)
    clock_start = 1_700_000_000.0             # a ROS time stamp, s
    node = FtcNodeWithoutRos(scenario, clock_start)
    dt = 1.0 / args.rate
    worst = -math.inf
    log = []
    wall = time.perf_counter()
    step_times = []
    for tick in range(int(round(args.horizon * args.rate))):
        node.on_odom(robot.odometry())        # executor delivers the latest messages
        node.on_joints(robot.joint_states())
        t0 = time.perf_counter()
        u = node.on_timer(clock_start + robot.t)
        step_times.append(time.perf_counter() - t0)
        robot.advance(dt, u)                  # the motors hold the command until the next tick
        margins = laws.constraint_margins(robot.params, robot.t, robot.state)
        worst = max(worst, 1.0 - min(margins))
        log.append((robot.t, *robot.state, *u))
    wall = time.perf_counter() - wall
    d = node.ctrl.diagnostics
    n = d["steps"]
    print(f"{n} timer callbacks at {args.rate:g} Hz over {args.horizon:g} s in {wall:.2f} s wall; "
          f"step() {1e6 * float(np.median(step_times)):.1f} us median (timer included)")
    print(f"max normalised error of the true state {worst:.3f} "
          f"({'envelopes held' if worst < 1 else 'an envelope was violated'}); "
          f"clamped {d['n_clamped']}, non-finite {d['n_nonfinite']}, limited {d['n_limited']}")

    from matplotlib.figure import Figure

    arr = np.array(log)
    t = arr[:, 0]
    fig = Figure(figsize=(8, 5), layout="constrained")
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    ref = np.array([laws.reference(robot.params, ti)[:2] for ti in t])
    k = np.array([laws.envelope_at(robot.params, laws.ENV_K, ti)[0] for ti in t])
    ax1.plot(t, np.hypot(ref[:, 0] - arr[:, 1], ref[:, 1] - arr[:, 2]), label="e (true)")
    ax1.plot(t, k, "k--", label="k(t)")
    ax1.set_ylabel("m")
    ax1.legend()
    ax2.step(t, arr[:, 6], where="post", label="u right (published)")
    ax2.step(t, arr[:, 7], where="post", label="u left (published)")
    ax2.set_xlabel("t (s)")
    ax2.set_ylabel("N·m")
    ax2.legend()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / "ros2_style_loop.png", dpi=100)
    return 0 if worst < 1 else 1


if __name__ == "__main__":
    raise SystemExit(main())
