"""Run the world contract suite against every world this project ships."""

from __future__ import annotations

from contract_suite import GatewayWorldContract, SimWorldContract


class TestSimWorld(SimWorldContract):
    pass


class TestGatewayWorld(GatewayWorldContract):
    pass
