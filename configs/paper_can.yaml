# Section V with the wheels on a CAN bus: every robot is a differential drive with ODrive
# motor drivers (CAN Simple protocol, fleet/odrive.dbc). Its ellipse comes from its wheels by
# eq. (1) (ERRATA 7): V = 2 m/s, L = 0.5 m give v^2/2 + w^2/32 <= 1. The robots send
# Set_Input_Vel frames; the world's driver model applies the wheel-speed limit, the watchdog
# and answers with Heartbeat and Get_Encoder_Estimates frames. Every frame goes to can.log.
name: paper-can
seed: 0
dt: 0.01
duration: 30.0
can:
  enabled: true
  watchdog_timeout: 0.2   # s: no valid command for this long -> the wheel stops
  lag_tau: 0.0            # s: first-order lag of the wheels (0: none)
  quantum: 0.0            # rev/s: velocity quantisation (0: none)
  log: candump            # or blf
robots:
  - id: 1
    pose: [0.0, 0.0, pi/2]
    wheels: {V: 2.0, L: 0.5, r: 0.1}
    can: {left: 0, right: 1}
    trajectory: {kind: paper}
  - id: 2
    pose: [-1.5, -1.5, 0.0]
    wheels: {V: 2.0, L: 0.5, r: 0.1}
    can: {left: 2, right: 3}
    d: 1.0
  - id: 3
    pose: [-3.0, -0.5, -pi/2]
    wheels: {V: 2.0, L: 0.5, r: 0.1}
    can: {left: 4, right: 5}
    d: 1.0
