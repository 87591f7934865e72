# The paper scenario (configs/paper.yaml, Section V) run through a secured Zenoh router:
#   fleet run configs/security/paper_secure.yaml --router
# The router authenticates every process by user/password and lets each publish only its own
# keys (router.json5); each process gets its own credentials. File paths below are relative to
# this file. DEMO CREDENTIALS: the passwords in this folder are public; see docs/security.md.
# Keep the scenario part identical to configs/paper.yaml (tests/test_security.py compares).
name: paper-secure
seed: 0
clock: lockstep
dt: 0.01
duration: 30.0
controller: paper
zenoh:
  mode: client                  # every process is a client of the router (--router implied)
  router_config: router.json5   # the router `fleet run` starts: authentication + ACL
  world_config: world.json5     # the world's credentials
robots:
  - id: 1
    pose: [0.0, 0.0, pi/2]
    a: sqrt(2)
    b: sqrt(32)
    trajectory: {kind: paper}
    zenoh_config: robot1.json5  # robot 1's credentials: it may publish only robot/1/...
  - id: 2
    pose: [-1.5, -1.5, 0.0]
    a: sqrt(2)
    b: sqrt(32)
    d: 1.0
    noise: {l: 0.0, psi: 0.0, beta: 0.0}
    zenoh_config: robot2.json5
  - id: 3
    pose: [-3.0, -0.5, -pi/2]
    a: sqrt(2)
    b: sqrt(32)
    d: 1.0
    noise: {l: 0.0, psi: 0.0, beta: 0.0}
    zenoh_config: robot3.json5
