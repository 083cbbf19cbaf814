"""Compute admission: a bounded queue per lane, served round-robin between keys,
a deadline on the wait, one verify per key, and work dropped when its client has gone."""

import asyncio

import pytest

from app.api.admission import Busy, ClientGone, Lane, TooManyWaiting
from app.api.errors import status_of


def _lane(**kw):
    args = dict(slots=1, max_waiting=50, max_per_key=50, deadline_s=60.0)
    return Lane("test", **{**args, **kw})


async def _settle():
    for _ in range(20):
        await asyncio.sleep(0)


def test_keys_are_served_round_robin_not_first_come():
    order = []

    async def main():
        lane = _lane()
        release = asyncio.Event()

        async def job(key, tag):
            async with lane.turn(key):
                order.append(tag)
                if tag == "hold":
                    await release.wait()

        tasks = [asyncio.ensure_future(job("a", "hold"))]
        await _settle()
        tasks += [asyncio.ensure_future(job("a", f"a{i}")) for i in range(5)]
        await _settle()
        tasks += [asyncio.ensure_future(job("b", f"b{i}")) for i in range(2)]
        await _settle()
        tasks.append(asyncio.ensure_future(job("c", "c0")))
        await _settle()
        assert lane.waiting == 8 and lane.running == 1
        release.set()
        await asyncio.gather(*tasks)
        assert lane.running == 0 and lane.waiting == 0

    asyncio.run(main())
    # FIFO would serve all of a's five before b and c: round-robin serves b and c after one of a's
    assert order == ["hold", "a0", "b0", "c0", "a1", "b1", "a2", "a3", "a4"]


def test_a_full_queue_is_503_and_a_key_over_its_share_is_429():
    async def main():
        lane = _lane(max_waiting=3, max_per_key=2)
        release = asyncio.Event()

        async def job(key):
            async with lane.turn(key):
                await release.wait()

        running = [asyncio.ensure_future(job(k)) for k in ("a", "b", "c", "d")]
        await _settle()
        assert lane.running == 1 and lane.waiting == 3
        with pytest.raises(Busy) as busy:
            async with lane.turn("e"):
                pass
        assert status_of(busy.value) == 503 and busy.value.headers["Retry-After"] == "1"
        # "a" holds one running slot; one more would be its second of two, so allowed in
        # principle, but the queue is full: with room, the share counts
        release.set()
        await asyncio.gather(*running)
        release.clear()
        held = [asyncio.ensure_future(job("a")) for _ in range(2)]
        await _settle()
        with pytest.raises(TooManyWaiting) as many:
            async with lane.turn("a"):
                pass
        assert status_of(many.value) == 429 and "at most 2" in many.value.message
        async with asyncio.timeout(5):
            release.set()
            await asyncio.gather(*held)
        assert lane.refused == 2

    asyncio.run(main())


def test_a_wait_past_the_deadline_is_503_and_frees_its_place():
    async def main():
        # the wait's expiry is asyncio's; the seconds left a turn yields are read on a clock that
        # stands still here, so they do not depend on how fast the machine runs this
        lane = _lane(deadline_s=0.05, clock=lambda: 1000.0)
        release = asyncio.Event()

        async def hold():
            async with lane.turn("a"):
                await release.wait()

        holder = asyncio.ensure_future(hold())
        await _settle()
        with pytest.raises(Busy) as busy:
            async with lane.turn("b"):
                pytest.fail("ran although the slot was never free")
        assert "within 0.05 s" in busy.value.message
        assert lane.waiting == 0 and lane.expired == 1
        release.set()
        await holder
        # the slot is free again, and the expired waiter did not take it
        async with lane.turn("b") as left_s:
            assert left_s == 0.05 and lane.running == 1
        assert lane.running == 0

    asyncio.run(main())


def test_a_client_gone_before_its_turn_is_dropped_without_running():
    ran = []

    async def main():
        lane = _lane()
        release = asyncio.Event()
        hang_up = asyncio.Event()

        async def hold():
            async with lane.turn("a"):
                await release.wait()

        async def gone():
            await hang_up.wait()

        async def job():
            async with lane.turn("b", gone):
                ran.append("b")

        holder = asyncio.ensure_future(hold())
        await _settle()
        waiter = asyncio.ensure_future(job())
        await _settle()
        assert lane.waiting == 1
        hang_up.set()  # the client disconnects while waiting
        with pytest.raises(ClientGone):
            await waiter
        assert lane.waiting == 0 and lane.dropped == 1
        release.set()
        await holder
        assert lane.running == 0

    asyncio.run(main())
    assert ran == []


def test_a_cancelled_waiter_hands_a_granted_slot_on():
    """A slot granted at the moment its waiter is cancelled must pass on, not leak."""

    async def main():
        lane = _lane()
        release = asyncio.Event()
        done = []

        async def hold():
            async with lane.turn("a"):
                await release.wait()

        async def job(tag):
            async with lane.turn(tag):
                done.append(tag)

        holder = asyncio.ensure_future(hold())
        await _settle()
        first = asyncio.ensure_future(job("b"))
        second = asyncio.ensure_future(job("c"))
        await _settle()
        release.set()
        await asyncio.sleep(0)  # the holder leaves: the slot is granted to "b" ...
        assert lane.running == 1 and lane.waiting == 1 and done == []
        first.cancel()  # ... which is cancelled before it runs
        await holder
        async with asyncio.timeout(5):
            await second
        assert done == ["c"] and lane.running == 0 and lane.waiting == 0

    asyncio.run(main())
