# STUB until the "Beyond one machine" issue fills it in: a Zenoh router service, the world and
# one service per robot of configs/paper.yaml, all through the router. Today the fleet starts
# with `fleet run configs/paper.yaml` (peer mode on loopback, no Docker needed).
services: {}
