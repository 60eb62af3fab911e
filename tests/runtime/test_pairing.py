"""Stamp pairing: the nearest secondary within tolerance, streaming, in bounded memory, whatever the stamps do."""
import numpy as np
import pytest

from ascsw.runtime.io.pairing import StampPairer

TOL = 0.02


def brute_force(primaries, secondaries, tol=TOL):
    """The rule, computed over the whole recording at once: nearest secondary stamp within tol (ties: earlier)."""
    out = []
    for c in primaries:
        best = None
        for s in secondaries:
            if abs(s - c) <= tol and (best is None or abs(s - c) < abs(best - c)):
                best = s
        out.append(best)
    return out


def stream(events, pairer):
    """Feed (arrival, kind, stamp) events in arrival order; return [(index, secondary stamp)] in release order,
    checking the memory bounds after every event."""
    out = []
    for arrival, kind, stamp, item in sorted(events, key=lambda e: e[0]):
        released = pairer.add_primary(stamp, arrival, item) if kind == "c" else pairer.add_secondary(stamp, arrival, stamp)
        out += [(r.primary, r.secondary) for r in released]
        assert pairer.waiting <= pairer.max_waiting + 1 and pairer.buffered <= pairer.max_buffered
    out += [(r.primary, r.secondary) for r in pairer.flush()]
    return out


def camera(n, fps=30.0, depth_offset=0.003, log_offset=0.003, skip=(), t0=100.0, colour_shift=None, depth_shift=None,
           jitter=0.0, seed=0):
    rng = np.random.default_rng(seed)
    events, colours, depths = [], [], []
    for i in range(n):
        t = t0 + i / fps + (rng.uniform(-jitter, jitter) if jitter else 0.0)
        c = t + (colour_shift or {}).get(i, 0.0)
        events.append((t, "c", c, i))
        colours.append(c)
        if i not in skip:
            d = t + depth_offset + (depth_shift or {}).get(i, 0.0)
            events.append((t + log_offset, "d", d, None))
            depths.append(d)
    return events, colours, depths


@pytest.mark.parametrize("depth_offset, log_offset", [(0.003, 0.003), (0.003, -0.001), (-0.004, -0.004),
                                                      (0.0, 0.001), (0.015, 0.03), (0.025, 0.025)])
def test_steady_streams_pair_exactly_as_the_whole_recording_rule(depth_offset, log_offset):
    events, colours, depths = camera(90, depth_offset=depth_offset, log_offset=log_offset, skip=(5, 6, 40), jitter=0.004)
    got = stream(events, StampPairer(TOL))
    assert [i for i, _ in got] == list(range(90))  # every frame out once, in order
    assert [s for _, s in got] == brute_force(colours, depths)


def test_depth_at_half_the_colour_rate_pairs_each_depth_twice():
    events, colours, _ = camera(60, skip=range(1, 60, 2))
    depths = [e[2] for e in events if e[1] == "d"]
    p = StampPairer(0.04)
    got = stream(events, p)
    assert [s for _, s in got] == brute_force(colours, depths, 0.04)
    assert p.stats["secondary_unmatched"] == 0


def test_one_colour_frame_stamped_a_second_in_the_past_costs_only_itself():
    """Issue 21.2: every later frame lost its depth and was held in memory until the end."""
    events, colours, depths = camera(200, log_offset=-0.001, colour_shift={3: -1.0})
    p = StampPairer(TOL)
    got = stream(events, p)
    paired = [s is not None for _, s in got]
    assert paired.count(False) == 1 and not paired[3]
    assert p.stats["unpaired"] == 1 and p.stats["secondary_unmatched"] == 1  # frame 3's own depth
    assert p.stats["stamp_jumps"] == 1  # forward again by 1.03 s (back was 0.97 s: under the 1 s threshold)


def test_depth_stamped_far_in_the_future_is_counted_and_never_held():
    events, _, _ = camera(200, depth_shift={i: 3600.0 for i in range(200)})
    p = StampPairer(TOL)
    got = stream(events, p)
    assert all(s is None for _, s in got)
    assert p.stats["unpaired"] == 200 and p.stats["secondary_unmatched"] == 200


@pytest.mark.parametrize("jump", [-5.0, -0.5, 7.0])
def test_a_clock_reset_of_both_streams_recovers(jump):
    """Both streams jump (a driver restart, sim time restarting): frames after the jump pair again at once."""
    shift = {i: jump for i in range(100, 200)}
    events, colours, depths = camera(200, colour_shift=shift, depth_shift=shift)
    p = StampPairer(TOL)
    got = stream(events, p)
    lost = [i for i, s in got if s is None]
    assert len(lost) <= 2, lost  # at most the frames at the seam
    assert [s for _, s in got][110:] == brute_force(colours[110:], depths)


def test_out_of_order_stamps_never_grow_memory_and_keep_every_frame():
    rng = np.random.default_rng(7)
    events = []
    for i in range(3000):
        arrival = i * 0.01
        kind = "c" if rng.random() < 0.5 else "d"
        stamp = float(rng.choice([arrival, arrival - rng.uniform(0, 5), arrival + rng.uniform(0, 5), 1e9]))
        events.append((arrival, kind, stamp, i))
    p = StampPairer(TOL, max_waiting=16, max_buffered=16)
    got = stream(events, p)
    primaries = [e[3] for e in events if e[1] == "c"]
    assert [i for i, _ in got] == primaries


def test_a_primary_without_a_stamp_keeps_its_place_and_is_not_counted():
    p = StampPairer(TOL)
    out = p.add_primary(1.0, 1.0, "a") + p.add_primary(None, 1.01, "broken") + p.add_secondary(1.001, 1.02, "d")
    out += p.flush()
    assert [(r.primary, r.secondary) for r in out] == [("a", "d"), ("broken", None)]
    assert p.stats["unpaired"] == 0 and p.stats["paired"] == 1


def test_a_waiting_frame_is_decided_within_max_wait_of_arrival_time():
    p = StampPairer(TOL, max_wait=0.2)
    assert p.add_primary(5.0, 10.0, "a") == []
    assert p.advance(10.1) == []
    (r,) = p.advance(10.2)
    assert r.primary == "a" and r.secondary is None


@pytest.mark.parametrize("depth_first", [True, False])
def test_repeated_stamps_give_each_frame_its_own_depth_not_the_first_of_the_run(depth_first):
    """A clock not yet set (or a driver repeating stamps): all 60 frames and depths carry one stamp. The oldest
    equal depth would be handed to every frame; each frame must get the one that came with it."""
    p = StampPairer(TOL)
    got = []
    for i in range(60):
        t = i / 30
        events = [("d", t - 0.001), ("c", t)] if depth_first else [("c", t), ("d", t + 0.001)]
        for kind, arrival in events:
            out = p.add_secondary(5.0, arrival, f"depth {i}") if kind == "d" else p.add_primary(5.0, arrival, i)
            got += [(r.primary, r.secondary) for r in out]
    got += [(r.primary, r.secondary) for r in p.flush()]
    assert [g[0] for g in got] == list(range(60))
    wrong = [(i, d) for i, d in got if d != f"depth {i}"]
    assert len(wrong) <= 1, wrong  # at most the very first decision, before its own depth can have arrived
