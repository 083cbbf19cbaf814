"""A fleet telematics client: from the truck's position to the damping for each bridge ahead.

    python examples/fleet_client.py --url http://127.0.0.1:8000 --key KEY \\
        --lat 52.42 --lon 6.02 --heading 20 --speed 85 [--distance 5000]

1. GET /v1/bridges/ahead: the bridges whose deck lies within 30 m of the line along the heading,
   nearest first;
2. POST /v1/optimal-damping: one call for all of them at the truck's speed (at most 50);
3. prints, per bridge, how far it is, whether the truck crosses it from its start, and the damping
   to set (or why there is none: an item's error is that bridge's, not the trip's).

The bridges of examples/inventory.csv (made-up decks along three roads in Overijssel; import
them with `POST /v1/bridges:import`) lie ahead of the default position.  Exit status 1 on an HTTP
error of either call, with the server's message.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

import httpx

MAX_ITEMS = 50


def plan(
    http: httpx.Client,
    *,
    lat: float,
    lon: float,
    heading_deg: float,
    speed_kmh: float,
    distance_m: float = 5000.0,
    vehicle_id: str = "harris2007-5axle",
) -> list[dict[str, Any]]:
    """Per bridge ahead, nearest first: {"bridge", "distance_m", "along_deck", "status", and
    "result" or "error"} (raises httpx.HTTPStatusError if either call fails as a whole)."""
    r = http.get(
        "/v1/bridges/ahead",
        params={"lat": lat, "lon": lon, "heading_deg": heading_deg, "distance_m": distance_m},
    )
    r.raise_for_status()
    ahead = r.json()["items"][:MAX_ITEMS]
    if not ahead:
        return []
    items = [{"bridge_id": a["bridge"]["id"], "speed_kmh": speed_kmh} for a in ahead]
    r = http.post("/v1/optimal-damping", json={"vehicle_id": vehicle_id, "items": items})
    r.raise_for_status()
    return [{**a, **answer} for a, answer in zip(ahead, r.json()["items"], strict=True)]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--url", default="http://127.0.0.1:8000")
    parser.add_argument("--key", required=True, help="an API key (client or admin)")
    parser.add_argument("--lat", type=float, default=52.42)
    parser.add_argument("--lon", type=float, default=6.02)
    parser.add_argument("--heading", type=float, default=20.0, help="degrees clockwise from north")
    parser.add_argument("--speed", type=float, default=85.0, help="km/h")
    parser.add_argument("--distance", type=float, default=5000.0, help="m ahead, at most 10000")
    parser.add_argument("--vehicle", default="harris2007-5axle")
    args = parser.parse_args(argv)
    with httpx.Client(base_url=args.url, headers={"X-API-Key": args.key}, timeout=30) as http:
        try:
            trip = plan(
                http,
                lat=args.lat,
                lon=args.lon,
                heading_deg=args.heading,
                speed_kmh=args.speed,
                distance_m=args.distance,
                vehicle_id=args.vehicle,
            )
        except httpx.HTTPStatusError as exc:
            print(f"{exc.response.status_code}: {exc.response.text}", file=sys.stderr)
            return 1
    if not trip:
        print("no bridge ahead")
    for stop in trip:
        name = stop["bridge"]["name"]
        way = "" if stop["along_deck"] else " (crossed from its end)"
        if stop["status"] == 200:
            res = stop["result"]
            print(
                f"{stop['distance_m']:7.0f} m  {name}{way}: set {res['damping_kns_m']:.1f} kNs/m "
                f"(DAE {res['dae']:.3f}, passive {res['dae_passive']:.3f})"
            )
        else:
            print(f"{stop['distance_m']:7.0f} m  {name}{way}: {stop['status']} {stop['error']['detail']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
