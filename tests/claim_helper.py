"""A claimant that only claims: `python tests/claim_helper.py ENDPOINT RUN_ID CLAIM_KEY`
prints {"key": ..., "id": ...} or {"key": ..., "refused": ...}; for tests/test_idclaim.py,
which starts many at once (a whole robot process each would cost a column's run)."""

from __future__ import annotations

import json
import sys

from fleet.node.idclaim import ClaimRefused, claim_over
from fleet.node.session import SessionOptions

if __name__ == "__main__":
    endpoint, run_id, key = sys.argv[1:4]
    try:
        robot = claim_over(SessionOptions("peer", (endpoint,), ("tcp/127.0.0.1:0",)), run_id,
                           key, timeout=60.0)
    except ClaimRefused as exc:
        print(json.dumps({"key": key, "refused": str(exc)}))
        sys.exit(5)
    print(json.dumps({"key": key, "id": robot}))
