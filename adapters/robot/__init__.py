"""MuJoCo KUKA LBR iiwa 7 robot adapter: fetches the object on the side intentd decides.

Entry points: :class:`adapters.robot.adapter.RobotAdapter` (Zenoh, real time),
:class:`adapters.robot.sim.RobotSim` (simulated time, no bus), ``intentd robot`` (app.py).
See docs/robot.md. Submodules are imported on demand (MuJoCo and Zenoh are heavy).
"""
