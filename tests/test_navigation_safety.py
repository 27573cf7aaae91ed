"""controller/navigation/safety.py: the reverse guard and the drift hazard under a current."""

import pytest

from mapless.controller.autonomy import build_autonomy
from mapless.controller.contract import velocity_to_action
from mapless.controller.navigation.config import SafetyConfig
from mapless.controller.navigation.safety import filter_actions
from mapless.controller.navigation.stack import NavigationStack

FENCE = (0.0, 100.0, 0.0, 100.0)


def stack_with(current=(0.0, 0.0), wall_behind_m=None, seen_behind=True, wall_abeam_m=None):
    """A stack with a vehicle at (50, 50) heading north; the water round it seen clear (or the
    strip astern left unseen), and a remembered wall wall_behind_m astern of its centre (or
    wall_abeam_m to starboard)."""
    stack = NavigationStack(1, fence=FENCE, current=current)
    g = stack.grids
    g.seen[0][20:32, 20:32] = True  # north and east 38 .. 62 m
    g.logodds[0][20:32, 20:32] = g.l_free
    if not seen_behind:
        g.seen[0][20:26, 25:27] = False  # the strip astern, north 38 .. 50 m
    if wall_behind_m is not None:
        i, _ = g.cell_of([0], [50.0 - wall_behind_m], [50.0])
        g.logodds[0][int(i[0]), 20:32] = g.l_max
    if wall_abeam_m is not None:
        _, j = g.cell_of([0], [50.0], [50.0 + wall_abeam_m])
        g.logodds[0][20:32, int(j[0])] = g.l_max
    stack.costs.reset(0, FENCE)
    return stack


def filtered(stack, action, psi=0.0):
    out, acted = filter_actions([action], stack.grids, stack.costs.fence, [0], [50.0], [50.0], [psi],
                                stack.current[[0]], stack.cfg.safety)
    return out[0], int(acted[0])


def test_reversing_into_water_seen_clear_is_allowed():
    assert filtered(stack_with(), [-0.2, 0.3]) == (pytest.approx([-0.2, 0.3]), 0)


def test_reversing_into_unseen_water_or_onto_a_remembered_wall_is_held():
    for stack in (stack_with(seen_behind=False), stack_with(wall_behind_m=3.0)):
        a, acted = filtered(stack, [-0.2, 0.3])
        assert a.tolist() == [0.0, 0.3] and acted == 1  # stopped, the policy's turn kept


def test_forward_commands_pass_untouched():
    assert filtered(stack_with(wall_behind_m=3.0), [0.6, -0.4]) == (pytest.approx([0.6, -0.4]), 0)


def test_a_current_setting_the_vehicle_onto_a_wall_astern_is_met_with_thrust():
    """0.4 m/s from ahead (setting south) with a wall 3 m astern: at rest the vehicle would be on the
    wall within the drift horizon, so a stop (or a reverse) becomes the surge that holds station."""
    stack = stack_with(current=(-0.4, 0.0), wall_behind_m=3.0)
    hold, _ = velocity_to_action(0.4, 0.0)
    for cmd in ([0.0, 0.2], [-0.2, 0.2], [0.05, 0.0]):
        a, acted = filtered(stack, cmd)
        assert a[0] == pytest.approx(hold) and a[1] == cmd[1] and acted == 2
    # a command stronger than the hold is the policy's to give
    assert filtered(stack, [0.8, 0.0]) == (pytest.approx([0.8, 0.0]), 0)


def test_a_set_the_hold_cannot_meet_leaves_the_command_alone():
    """0.4 m/s abeam (setting east, a little ahead) onto a wall 3 m to starboard: surge along the
    heading cannot stop that drift, so the policy's command (its surge, its turn) stands rather
    than being cut to the hold astern; with a current from ahead and a little abeam, the wall
    astern is still met by the hold."""
    abeam = stack_with(current=(0.05, 0.4), wall_abeam_m=3.0)
    for cmd in ([0.0, 0.2], [0.3, -0.5]):
        assert filtered(abeam, cmd) == (pytest.approx(cmd), 0)
    ahead = stack_with(current=(-0.4, 0.1), wall_behind_m=3.0)
    hold, _ = velocity_to_action(0.4, 0.0)
    a, acted = filtered(ahead, [0.0, 0.2])
    assert a[0] == pytest.approx(hold) and acted == 2


def test_no_hazard_without_a_current_or_without_a_wall_in_its_way():
    assert filtered(stack_with(current=(0.0, 0.0), wall_behind_m=3.0), [0.0, 0.2])[1] == 0
    assert filtered(stack_with(current=(-0.4, 0.0)), [0.0, 0.2])[1] == 0  # nothing astern
    # the wall far astern, beyond what the current carries the vehicle in the horizon
    assert filtered(stack_with(current=(-0.4, 0.0), wall_behind_m=10.0), [0.0, 0.2])[1] == 0
    # a cross current (setting east) does not carry the vehicle onto the wall astern
    assert filtered(stack_with(current=(0.0, 0.4), wall_behind_m=3.0), [0.0, 0.2])[1] == 0
    off = stack_with(current=(-0.4, 0.0), wall_behind_m=3.0)
    off.cfg = type(off.cfg)(safety=SafetyConfig(drift_horizon_s=0.0))
    assert filtered(off, [0.0, 0.2])[1] == 0


def test_the_stack_counts_the_ticks_a_filter_acted():
    stack = stack_with(wall_behind_m=3.0)
    stack.command([0], [[-0.2, 0.0]], [50.0], [50.0], [0.0])
    stack.command([0], [[0.5, 0.0]], [50.0], [50.0], [0.0])
    assert stack.safety_acts[0] == 1


def test_the_controllers_current_reaches_the_filter_through_the_autonomy_tick():
    """Autonomy.set_current (the onboard estimate, each tick) arms the drift hazard as `mapless
    eval`'s scenario current does, and the current outlives a new mission."""
    autonomy = build_autonomy({}, fence=FENCE, navigation="stack")
    backend = autonomy.navigators[0]
    prepared = stack_with(wall_behind_m=3.0)
    backend.stack.grids, backend.stack.costs = prepared.grids, prepared.costs
    hold, _ = velocity_to_action(0.4, 0.0)
    assert autonomy.command_one([0.0, 0.2], 50.0, 50.0, 0.0, 0.0) == pytest.approx([0.0, 0.2])  # still water
    autonomy.set_current((-0.4, 0.0))  # setting south, onto the wall astern
    assert autonomy.command_one([0.0, 0.2], 50.0, 50.0, 0.0, 0.0) == pytest.approx([hold, 0.2])
    autonomy.start(fence=FENCE)
    assert backend.stack.current[0].tolist() == [-0.4, 0.0]
    autonomy.set_current((0.0, 0.0))
    assert backend.stack.current[0].tolist() == [0.0, 0.0]
