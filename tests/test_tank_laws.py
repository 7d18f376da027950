"""The tank's three laws (eqs. 34-36 in discrete time, offboard/control/tank.py)
against hand-computed cases: update (debit), credit (eta, beta, E+), gate
(alpha, predictive need, E-, hysteresis)."""
import pytest

from offboard.control.tank import tank_credit, tank_debit, tank_gate

E_MIN, E_MAX, HYS = 5.0, 20.0, 0.5


# -- update: what an active port exchanged leaves (or enters) the tank -------

@pytest.mark.parametrize("E, drawn, expect", [
    (10.0, 3.0, (7.0, 0.0)),      # a draw leaves the tank
    (10.0, -4.0, (14.0, 0.0)),    # energy handed back enters it
    (18.0, -4.0, (20.0, 0.0)),    # ... up to E+ only (the 2 J above are dissipated)
    (22.0, -1.0, (22.0, 0.0)),    # a tank above E+ is not raised further
    (22.0, 1.0, (21.0, 0.0)),     # but pays from there
    (6.0, 3.0, (5.0, 2.0)),       # never below E-: 2 J unpaid, counted
    (4.0, 1.0, (4.0, 1.0)),       # already below E- (E_t(0) small): stays, all unpaid
    (4.0, 0.0, (4.0, 0.0)),       # nothing drawn, nothing unpaid
    (5.0, -0.25, (5.25, 0.0)),
])
def test_debit_books_the_port_energy_never_below_E_min_and_counts_what_it_could_not_pay(E, drawn, expect):
    assert tank_debit(E, drawn, E_MIN, E_MAX) == pytest.approx(expect, abs=1e-12)


def test_debit_is_exact_energy_bookkeeping_above_E_min():
    E = 12.0
    for d in (0.1, -0.3, 0.7, 1.1, -0.05):
        E, unpaid = tank_debit(E, d, E_MIN, E_MAX)
        assert unpaid == 0.0
    assert E == pytest.approx(12.0 - 1.55, abs=1e-12)


# -- credit: eta of the damper's dissipation, nothing above E+ ---------------

@pytest.mark.parametrize("E, D, eta, expect", [
    (10.0, 2.0, 0.5, (11.0, 1.0)),     # eta D enters
    (10.0, 2.0, 1.0, (12.0, 1.0)),
    (10.0, 2.0, 0.25, (10.5, 1.0)),
    (10.0, -1.0, 0.5, (9.0, 1.0)),     # a damper that injected energy is charged in full, eta or not
    (19.5, 2.0, 0.5, (20.0, 0.0)),     # beta = 0: filled to E+, the rest stays dissipated
    (21.0, 1.0, 0.5, (21.0, 0.0)),     # above E+: nothing enters
    (19.0, 2.0, 0.5, (20.0, 1.0)),     # exactly reaching E+ still counts (beta = 1)
])
def test_credit_routes_eta_of_the_dissipation_and_stops_at_E_max(E, D, eta, expect):
    assert tank_credit(E, D, eta, E_MAX) == pytest.approx(expect, abs=1e-12)


# -- gate: alpha, predictive, with hysteresis ---------------------------------

@pytest.mark.parametrize("E, alpha_prev, need, expect", [
    (10.0, 1.0, 4.0, 1.0),     # 10 - 4 >= 5: stays open
    (10.0, 1.0, 5.0, 1.0),     # exactly E- after the draw: open
    (10.0, 1.0, 5.01, 0.0),    # the next draw would take it below E-: closes *before*
    (5.0, 1.0, 0.0, 1.0),
    (4.99, 1.0, 0.0, 0.0),
    (10.0, 0.0, 4.6, 0.0),     # closed: re-opens only above E- + hysteresis after the draw
    (10.0, 0.0, 4.5, 1.0),
    (5.4, 0.0, 0.0, 0.0),      # inside the hysteresis band: stays closed
    (5.5, 0.0, 0.0, 1.0),
])
def test_gate_is_predictive_and_has_hysteresis(E, alpha_prev, need, expect):
    assert tank_gate(E, alpha_prev, need, E_MIN, HYS) == expect


def test_a_gated_port_drawing_steadily_closes_before_E_min_and_reopens_after_refilling_past_the_band():
    # a port drawing 0.3 J a period, gated with twice that (safety factor 2),
    # then a damper dissipating 0.4 J a period at eta = 0.5 -- by hand:
    # E 6.0 -> open, 5.7 -> open, 5.4 -> 5.4 - 0.6 < 5: closed;
    # refill 5.6, 5.8, 6.0 (< 5.5 + 0.6), 6.2 -> open again
    E, alpha, draws = 6.0, 1.0, 0
    for _ in range(10):
        alpha = tank_gate(E, alpha, 0.6, E_MIN, HYS)
        if alpha < 0.5:
            break
        E, unpaid = tank_debit(E, 0.3, E_MIN, E_MAX)
        assert unpaid == 0.0
        draws += 1
    assert draws == 2 and E == pytest.approx(5.4) and alpha == 0.0
    credits = 0
    while tank_gate(E, alpha, 0.6, E_MIN, HYS) < 0.5:
        E, beta = tank_credit(E, 0.4, 0.5, E_MAX)
        assert beta == 1.0
        credits += 1
    assert credits == 4 and E == pytest.approx(6.2)
