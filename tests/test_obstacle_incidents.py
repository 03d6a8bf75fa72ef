"""Phase 2 in a world with obstacles: sites in free space, flights along shortest free paths."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.sparse.csgraph import shortest_path
from shapely.geometry import LineString, Point

from tocc_env.incidents import IncidentManager
from tocc_env.scenario import Scenario

OBSTACLES = (((20.0, 20.0), (40.0, 20.0), (40.0, 50.0), (20.0, 50.0)),
             ((60.0, 60.0), (85.0, 62.0), (70.0, 90.0)),
             ((48.0, 30.0), (52.0, 30.0), (52.0, 100.0), (48.0, 100.0)))   # a wall from the top
AREA = ((0.0, 0.0), (100.0, 0.0), (100.0, 70.0), (70.0, 100.0), (0.0, 100.0))
FAST = {"dt": 0.05, "resolution": 20, "dwell_time": 0.0, "horizon": 5000.0}


def _world(**changes) -> Scenario:
    body = {"speeds": (1.0, 2.0, 1.5), "obstacles": OBSTACLES, "area": AREA,
            "disturbance": 0.0, **FAST}
    body.update(changes)
    return Scenario(**body)


def _free_points(sc: Scenario, rng: np.random.Generator, count: int) -> np.ndarray:
    out = []
    while len(out) < count:
        p = rng.uniform(0.0, sc.side, 2)
        if not sc.where_blocked(p):
            out.append(p)
    return np.array(out)


def _reference_distance(sc: Scenario, a, b) -> float:
    """Shortest free path a → b by an independent visibility graph: every vertex of the free
    polygon, sight lines tested by shapely (a segment along the boundary counts), Dijkstra."""
    shape = sc.free_space.shape
    rings = [shape.exterior, *shape.interiors] if shape.geom_type == "Polygon" else \
        [r for g in shape.geoms for r in (g.exterior, *g.interiors)]
    nodes = [np.asarray(a, float), np.asarray(b, float)]
    nodes += [np.asarray(c) for r in rings for c in r.coords[:-1]]
    k = len(nodes)
    weights = np.zeros((k, k))
    for i in range(k):
        for j in range(i + 1, k):
            if shape.covers(LineString([nodes[i], nodes[j]])):
                weights[i, j] = weights[j, i] = np.hypot(*(nodes[i] - nodes[j]))
    return float(shortest_path(weights, method="D", directed=False, indices=0)[1])


def _step(m: IncidentManager, sc: Scenario, positions, t, velocity=None):
    """One env step as the sim takes it: the manager's move, then the covering robots slid."""
    velocity = np.zeros_like(positions) if velocity is None else velocity
    new, used, reached = m.advance(positions, velocity, t, sc.step_period)
    slid = sc.free_space.slide(positions, new)
    keep = m.flown
    slid[keep] = new[keep]
    return slid, used, reached


def _fly(m: IncidentManager, sc: Scenario, positions, t=0.0, limit=20_000):
    """Steps until the last accident is reached; every step's positions, and the end time."""
    trail = [positions.copy()]
    for _ in range(limit):
        positions, _, _ = _step(m, sc, positions, t)
        t += sc.step_period
        trail.append(positions.copy())
        if m.log[-1].resolved:
            return np.array(trail), t
    raise AssertionError("the accident was not reached")


# ---- sites --------------------------------------------------------------------------------------
@pytest.mark.parametrize(("site", "where"), [((30.0, 30.0), r"inside obstacles\[0\]"),
                                             ((50.0, 80.0), r"inside obstacles\[2\]"),
                                             ((95.0, 95.0), "outside the area")])
def test_an_accident_in_an_obstacle_or_outside_the_area_is_refused(site, where):
    sc = _world()
    m = IncidentManager(sc)
    with pytest.raises(ValueError, match=rf"accident position \({site[0]}, {site[1]}\) is {where}"):
        m.add(site, 0.0, np.array([[5.0, 5.0], [10.0, 90.0], [90.0, 10.0]]))
    assert m.log == [] and not m.dispatched.any()
    m.add((45.0, 80.0), 0.0, np.array([[5.0, 5.0], [10.0, 90.0], [90.0, 10.0]]))
    assert len(m.log) == 1


def test_random_accidents_happen_in_free_space_and_take_d_free_over_v():
    sc = _world(speeds=(5.0, 8.0, 6.0), accident_rate=0.5, dwell_time=1.0)
    m = IncidentManager(sc, np.random.default_rng(3))
    positions = _free_points(sc, np.random.default_rng(4), 3)
    rng = np.random.default_rng(5)
    t = 0.0
    for _ in range(3000):
        # Covering robots wander (and are slid along the walls they are pushed into).
        velocity = rng.uniform(-1, 1, (3, 2)) * sc.speeds_array[:, None]
        positions, _, _ = _step(m, sc, positions, t, velocity)
        t += sc.step_period
        assert sc.free_space.contains(positions).all()
    assert len(m.log) > 50
    assert all(sc.where_blocked(a.position) == "" for a in m.log)
    done = [a for a in m.log if a.resolved]
    assert len(done) > 30
    assert any(a.dispatch_time > a.time for a in done)   # some waited for a robot
    for a in done:
        flight = a.arrival_time - a.dispatch_time
        assert flight == pytest.approx(a.distance / sc.speeds[a.robot], rel=1e-9)


# ---- dispatch -----------------------------------------------------------------------------------
def test_the_robot_sent_is_the_first_to_arrive_around_the_obstacles():
    sc = _world()
    rng = np.random.default_rng(0)
    bent = 0
    for _ in range(40):
        positions = _free_points(sc, rng, 3)
        site = sc.risk.sample(rng, 0.0, 1)[0]
        times = np.array([_reference_distance(sc, p, site) for p in positions]) / sc.speeds_array
        euclid = np.linalg.norm(positions - site, axis=1) / sc.speeds_array
        m = IncidentManager(sc)
        record = m.add(site, 0.0, positions)
        order = np.sort(times)
        if order[1] - order[0] > 1e-6 * order[1]:   # not a near tie
            assert record.robot == int(np.argmin(times))
        bent += int(np.argmin(euclid) != np.argmin(times))
        assert record.distance == pytest.approx(
            _reference_distance(sc, positions[record.robot], site), rel=1e-6)
    assert bent > 0   # some choices differ from the straight-line ones


def test_a_straight_line_neighbour_behind_a_wall_is_not_sent():
    sc = _world(speeds=(1.0, 1.0))
    positions = np.array([[46.0, 80.0], [75.0, 40.0]])   # robot 0 is 8 m away, behind the wall
    m = IncidentManager(sc)
    record = m.add((54.0, 80.0), 0.0, positions)
    assert record.robot == 1
    assert record.distance == pytest.approx(sc.free_space.distance(positions[1], (54.0, 80.0)))


# ---- the flight ---------------------------------------------------------------------------------
def test_response_time_is_the_free_space_distance_over_the_speed():
    sc = _world()
    free = sc.free_space
    rng = np.random.default_rng(1)
    corners = 0
    for _ in range(30):
        positions = _free_points(sc, rng, 3)
        site = tuple(sc.risk.sample(rng, 0.0, 1)[0])
        m = IncidentManager(sc)
        record = m.add(site, 0.0, positions)
        i, v = record.robot, sc.speeds[record.robot]
        path = free.shortest_path(positions[i], site)
        corners += len(path) - 2
        trail, _ = _fly(m, sc, positions)
        done = m.log[-1]
        assert done.response_time == pytest.approx(free.distance(positions[i], site) / v,
                                                   rel=1e-9)
        assert done.response_time == pytest.approx(_reference_distance(sc, positions[i], site) / v,
                                                   rel=1e-6)
        np.testing.assert_array_equal(trail[-1, i], site)
        # Never inside an obstacle: every step ends in free space and on the planned path,
        # which free space covers.
        route = LineString(path)
        assert free.shape.buffer(1e-9).covers(route)
        assert free.contains(trail[:, i]).all()
        assert max(route.distance(Point(p)) for p in trail[:, i]) < 1e-9
        # The others stayed put.
        others = np.arange(3) != i
        assert (trail[:, others] == positions[others]).all()
    assert corners > 10


def test_a_robot_sent_within_a_step_turns_corners_within_steps():
    """Long steps (1 s at 2 m/s): the flight turns corners inside a step, and is still exact."""
    sc = _world(speeds=(2.0,), dt=1.0)
    free = sc.free_space
    start = np.array([[10.0, 90.0]])
    site = (90.0, 50.0)
    path = free.shortest_path(start[0], site)
    assert len(path) >= 4
    m = IncidentManager(sc)
    m.add(site, 0.0, start)
    trail, _ = _fly(m, sc, start)
    assert m.log[-1].response_time == pytest.approx(free.distance(start[0], site) / 2.0, rel=1e-9)
    route = LineString(path)
    assert max(route.distance(Point(p)) for p in trail[:, 0]) < 1e-9
    # Steps whose chord cuts a corner exist, which is why the caller must not slide them.
    chords = [LineString(trail[k:k + 2, 0]) for k in range(len(trail) - 1)]
    assert any(not free.shape.covers(c) for c in chords)


def test_with_the_disturbance_the_flight_stays_in_free_space_and_arrives():
    sc = _world(disturbance=0.6, disturbance_frequency=0.7)
    free = sc.free_space
    rng = np.random.default_rng(2)
    walls = 0
    for _ in range(12):
        positions = _free_points(sc, rng, 3)
        site = tuple(sc.risk.sample(rng, 0.0, 1)[0])
        m = IncidentManager(sc)
        record = m.add(site, 0.0, positions)
        i, v = record.robot, sc.speeds[record.robot]
        t, trail, free_moves = 0.0, [positions[i].copy()], []
        while not m.log[-1].resolved:
            before = positions
            positions, used, _ = _step(m, sc, positions, t)
            assert np.linalg.norm(used[i]) <= v * (1 + 1e-9)
            # The recorded command is what moved it, but where a wall stopped it.
            gap = positions[i] - (before[i] + used[i] * sc.step_period
                                  + sc.disturbance_displacement(t, sc.step_period))
            free_moves.append(np.linalg.norm(gap) <= 1e-9)
            t += sc.step_period
            trail.append(positions[i].copy())
            assert t < 1000
        walls += len(free_moves) - sum(free_moves)
        assert np.mean(free_moves) > 0.8
        assert free.contains(np.array(trail)).all()
        np.testing.assert_array_equal(trail[-1], site)
        legs = len(free.shortest_path(trail[0], site)) - 1
        bound = legs * 2 * sc.disturbance / sc.disturbance_frequency / v + sc.step_period
        assert abs(m.log[-1].response_time - record.distance / v) <= bound
    assert walls > 0   # the disturbance did push a robot into a wall


# ---- waiting, failures ---------------------------------------------------------------------------
def test_an_accident_no_robot_can_reach_waits_without_blocking_the_queue():
    wall = ((45.0, -5.0), (55.0, -5.0), (55.0, 105.0), (45.0, 105.0))
    sc = Scenario(speeds=(1.0,), obstacles=(wall,), allow_disconnected=True, disturbance=0.0,
                  **{**FAST, "dwell_time": 2.0})
    m = IncidentManager(sc)
    positions = np.array([[20.0, 50.0]])
    far = m.add((80.0, 50.0), 0.0, positions)       # the other piece: nobody can go
    assert far.robot is None and list(m._queue) == [0]
    near = m.add((20.0, 60.0), 0.0, positions)
    assert near.robot == 0
    later = m.add((30.0, 60.0), 0.0, positions)      # waits for the robot, behind `far`
    assert later.robot is None and list(m._queue) == [0, 2]
    t = 0.0
    for _ in range(1000):
        positions, _, _ = _step(m, sc, positions, t)
        t += sc.step_period
        if m.log[2].resolved:
            break
    assert m.log[1].resolved and m.log[2].resolved and not m.log[0].resolved
    assert m.log[2].dispatch_time == pytest.approx(10.0 + 2.0)   # after the dwell at (20, 60)
    assert list(m._queue) == [0]


def test_a_robot_failing_on_its_way_hands_its_accident_to_the_next():
    sc = _world()
    free = sc.free_space
    positions = np.array([[10.0, 90.0], [30.0, 5.0], [5.0, 5.0]])
    site = (75.0, 30.0)
    m = IncidentManager(sc)
    record = m.add(site, 0.0, positions)
    first = record.robot
    t = 0.0
    for _ in range(100):
        positions, _, _ = _step(m, sc, positions, t)
        t += sc.step_period
    m.fail(first, positions, t)
    handed = m.log[0]
    assert handed.robot != first and handed.dispatch_time == t
    j = handed.robot
    start = positions[j].copy()
    trail, _ = _fly(m, sc, positions, t)
    assert m.log[0].arrival_time == pytest.approx(t + free.distance(start, site) / sc.speeds[j],
                                                  rel=1e-9)
    assert free.contains(trail[:, j]).all()


def test_a_square_world_keeps_the_straight_flight():
    sc = Scenario(speeds=(1.0, 1.0), disturbance=0.0, **FAST)
    m = IncidentManager(sc)
    assert m._free is None
    record = m.add((30.0, 40.0), 0.0, np.array([[0.0, 0.0], [90.0, 90.0]]))
    assert record.distance == 50.0 and record.robot == 0
