"""An example BFD client, written against /openapi.json with httpx.

    python examples/client.py --url http://127.0.0.1:8000 --key KEY [--bridge ID] [--speed 72 --speed 90]

Checks that the server's OpenAPI document has the operations it uses, lists the bridges, and for
one bridge (the first, unless --bridge) asks for the optimal drive-axle damping at each speed on the
stored profile, printing c_hat, the DAE there and the passive DAE.  Exit status 1 on any HTTP error,
with the server's message.
"""

from __future__ import annotations

import argparse
import sys

import httpx

USES = {
    ("get", "/v1/bridges"),
    ("get", "/v1/vehicles"),
    ("post", "/v1/bridges/{bridge_id}/optimal-damping"),
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--url", default="http://127.0.0.1:8000")
    parser.add_argument("--key", required=True, help="an API key (client or admin)")
    parser.add_argument("--bridge", help="bridge id (default: the first listed)")
    parser.add_argument("--vehicle", default="harris2007-5axle")
    parser.add_argument("--speed", type=float, action="append", help="km/h; repeat for several")
    args = parser.parse_args(argv)
    with httpx.Client(base_url=args.url, headers={"X-API-Key": args.key}, timeout=30) as api:
        spec = api.get("/openapi.json").json()
        missing = [f"{m.upper()} {p}" for m, p in sorted(USES) if m not in spec["paths"].get(p, {})]
        if missing:
            print(f"the server's API lacks: {', '.join(missing)}", file=sys.stderr)
            return 1
        bridges = api.get("/v1/bridges", params={"limit": 10})
        if bridges.is_error:
            return _fail(bridges)
        items = bridges.json()["items"]
        print(f"{bridges.json()['total']} bridge(s): " + ", ".join(f"{b['id']} ({b['name']})" for b in items))
        if not items and not args.bridge:
            return 0
        bridge = args.bridge or items[0]["id"]
        print(f"{'speed km/h':>10} {'c_hat kNs/m':>12} {'DAE':>8} {'DAE passive':>12}")
        for speed in args.speed or [72.0, 83.4, 100.0]:
            r = api.post(
                f"/v1/bridges/{bridge}/optimal-damping", json={"vehicle_id": args.vehicle, "speed_kmh": speed}
            )
            if r.is_error:
                return _fail(r)
            body = r.json()
            c_hat, dae, passive = body["damping_kns_m"], body["dae"], body["dae_passive"]
            print(f"{speed:>10.1f} {c_hat:>12.2f} {dae:>8.4f} {passive:>12.4f}")
    return 0


def _fail(response: httpx.Response) -> int:
    try:
        detail = response.json().get("detail")
    except ValueError:
        detail = response.text
    print(f"HTTP {response.status_code}: {detail}", file=sys.stderr)
    return 1


if __name__ == "__main__":
    raise SystemExit(main())
