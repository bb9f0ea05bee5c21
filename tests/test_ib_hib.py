"""H-IB solver: the paper's tutorial, limits of beta, invariants, plain IB and copy merging."""

from __future__ import annotations

from functools import partial

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.special import xlogy

from ashita.errors import AshitaError
from ashita.ib.hib import HIBConfig, KLDirection, Precision, StopRule, solve_hib
from ashita.ib.measures import safe_log

# The tutorial's tables with rows = conditioning variable (the paper prints the transposes).
O_GIVEN_X = np.array(
    [
        [0.7, 0.1, 0.1, 0.1],
        [0.6, 0.1, 0.2, 0.1],
        [0.1, 0.1, 0.1, 0.7],
        [0.1, 0.1, 0.1, 0.7],
        [0.1, 0.6, 0.2, 0.1],
    ]
)
U_GIVEN_O = np.array([[0.8, 0.1, 0.1], [0.2, 0.7, 0.1], [0.1, 0.1, 0.8], [0.1, 0.1, 0.8]])
T_GIVEN_U = np.array([[0.9, 0.1], [0.1, 0.9], [0.2, 0.8]])
ITEMS, SUBTASKS, TASKS = "pqrs", "ABC", ("Gamma", "Omega")

# The exact solver (strict |dC| < tol rule, float64, copies merged only up to rounding): the tests
# below check it against the paper's tables, limits and a direct implementation.
Strict = partial(HIBConfig, stop_rule=StopRule.STRICT)


def random_problem(seed: int, n_levels: int = 3) -> tuple[np.ndarray, list[np.ndarray]]:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 9))
    widths = [int(rng.integers(2, 6)) for _ in range(n_levels)]
    relevance = rng.dirichlet(np.full(widths[0], rng.uniform(0.3, 2.0)), size=n)
    chain = [rng.dirichlet(np.ones(b), size=a) for a, b in zip(widths, widths[1:], strict=False)]
    return relevance, chain


def realistic_problem(n: int = 80, seed: int = 0) -> tuple[np.ndarray, list[np.ndarray]]:
    """Peaked softmax relevance over 12 items of noisy views of a few objects; tree chain 12-4-2."""
    rng = np.random.default_rng(seed)
    items = rng.normal(size=(12, 16))
    items /= np.linalg.norm(items, axis=1, keepdims=True)
    objects = items[rng.integers(0, 12, size=20)] + 0.2 * rng.normal(size=(20, 16))
    feats = objects[rng.integers(0, 20, size=n)] + 0.3 * rng.normal(size=(n, 16))
    feats /= np.linalg.norm(feats, axis=1, keepdims=True)
    logits = feats @ items.T / 0.1
    relevance = np.exp(logits - logits.max(axis=1, keepdims=True))
    relevance /= relevance.sum(axis=1, keepdims=True)
    return relevance, [np.eye(4)[np.arange(12) % 4], np.eye(2)[np.arange(4) % 2]]


def assert_same_solution(a, b, atol: float = 1e-8) -> None:
    assert a.iterations == b.iterations
    for level_a, level_b in zip(a.levels, b.levels, strict=True):
        np.testing.assert_allclose(
            level_a.p_s_given_prev, level_b.p_s_given_prev, atol=atol, rtol=0
        )
        np.testing.assert_allclose(level_a.p_s, level_b.p_s, atol=atol, rtol=0)
        np.testing.assert_allclose(level_a.p_t_given_s, level_b.p_t_given_s, atol=atol, rtol=0)
        np.testing.assert_array_equal(level_a.assignment, level_b.assignment)


# --- the tutorial of the paper's supplementary material -------------------------------------


def test_tutorial_first_update_of_the_item_level():
    result = solve_hib(
        O_GIVEN_X, [U_GIVEN_O, T_GIVEN_U], config=Strict(beta=100, min_iters=1, max_iters=1)
    )
    items = result.levels[0]
    # Table P_1(S_O|X) of the paper (printed there with columns = primitives), to one decimal.
    expected = np.array(
        [
            [1, 0, 0, 0, 0],
            [0, 1, 0, 0, 0],
            [0, 0, 0.5, 0.5, 0],
            [0, 0, 0.5, 0.5, 0],
            [0, 0, 0, 0, 1],
        ]
    )
    np.testing.assert_array_equal(np.round(items.p_s_given_prev, 1), expected)
    # x3 and x4 share two identical clusters exactly half and half.
    np.testing.assert_allclose(items.p_s_given_prev[2:4, 2:4], 0.5, atol=1e-12)
    np.testing.assert_allclose(items.p_t_given_s[2], items.p_t_given_s[3], atol=1e-15)
    # Table P_1(O|S_O), and the labels p, p, s, q of the four objects.
    np.testing.assert_array_equal(np.round(items.p_t_given_s, 1), O_GIVEN_X)
    labels = [ITEMS[i] for i in np.argmax(items.p_t_given_s, axis=1)]
    assert [labels[c] for c in items.assignment] == ["p", "p", "s", "s", "q"]


def test_tutorial_final_hierarchy():
    result = solve_hib(O_GIVEN_X, [U_GIVEN_O, T_GIVEN_U], config=Strict(beta=100))
    assert result.converged and result.monotone
    item_level, subtask_level, task_level = result.levels
    item_of = item_level.assignment
    subtask_of = subtask_level.assignment[item_of]
    task_of = task_level.assignment[subtask_of]
    item_label = np.array(list(ITEMS))[np.argmax(item_level.p_t_given_s, axis=1)]
    subtask_label = np.array(list(SUBTASKS))[np.argmax(subtask_level.p_t_given_s, axis=1)]
    task_label = np.array(TASKS)[np.argmax(task_level.p_t_given_s, axis=1)]
    # x1 and x2: two objects labelled p, in one subtask A, in task Gamma.
    assert item_of[0] != item_of[1] and list(item_label[item_of[:2]]) == ["p", "p"]
    assert subtask_of[0] == subtask_of[1] and subtask_label[subtask_of[0]] == "A"
    # x3, x4: one object s in subtask C; x5: object q in subtask B; both subtasks in task Omega.
    assert item_of[2] == item_of[3] and item_label[item_of[2]] == "s"
    assert item_label[item_of[4]] == "q"
    assert subtask_label[subtask_of[2]] == "C" and subtask_label[subtask_of[4]] == "B"
    assert subtask_of[2] != subtask_of[4]
    assert task_of[2] == task_of[4] != task_of[0]
    assert task_label[task_of[0]] == "Gamma" and task_label[task_of[2]] == "Omega"


# --- limits and simple cases ----------------------------------------------------------------


def test_identical_inputs_end_in_one_shared_distribution():
    relevance = np.array([[0.7, 0.2, 0.1], [0.7, 0.2, 0.1], [0.1, 0.2, 0.7], [0.2, 0.2, 0.6]])
    for merge in (True, False):
        result = solve_hib(
            relevance,
            [np.array([[1.0, 0], [0.5, 0.5], [0, 1]])],
            config=Strict(beta=20, merge_copies=merge),
        )
        for level in result.levels[:1]:
            np.testing.assert_allclose(level.p_s_given_prev[0], level.p_s_given_prev[1], atol=1e-14)
            assert level.assignment[0] == level.assignment[1]
    # With merging, the two Kronecker clusters of x1 and x2 are copies and become one.
    assert result.levels[0].group[0] != result.levels[0].group[1]
    merged = solve_hib(relevance, config=Strict(beta=20))
    assert merged.levels[0].group[0] == merged.levels[0].group[1]


@pytest.mark.parametrize("beta", [0.0, 1e-3])
def test_small_beta_collapses_everything_into_one_effective_cluster(beta):
    relevance, chain = random_problem(3)
    result = solve_hib(relevance, chain, config=Strict(beta=beta))
    for k, level in enumerate(result.levels):
        marginal = result.p_x @ result.relevance[k]
        used = np.unique(level.assignment)
        np.testing.assert_allclose(
            level.p_t_given_s[used], np.tile(marginal, (used.size, 1)), atol=1e-2 if beta else 1e-12
        )


def test_large_beta_keeps_different_inputs_apart():
    relevance = np.array([[0.8, 0.1, 0.1], [0.1, 0.8, 0.1], [0.1, 0.1, 0.8], [0.45, 0.45, 0.1]])
    result = solve_hib(relevance, config=Strict(beta=200))
    assert len(set(result.levels[0].assignment)) == 4
    np.testing.assert_allclose(
        result.levels[0].p_t_given_s[result.levels[0].assignment], relevance, atol=1e-6
    )


def test_dead_clusters_stay_dead():
    # x2 has no mass: its Kronecker cluster starts dead at every level and must stay an exact zero.
    relevance, chain = random_problem(5)
    p_x = np.full(relevance.shape[0], 1.0 / (relevance.shape[0] - 1))
    p_x[1] = 0.0
    results = [
        solve_hib(relevance, chain, p_x, Strict(beta=5, merge_copies=m)) for m in (True, False)
    ]
    for result in results:
        for level in result.levels:
            assert level.p_s[1] == 0.0 and level.group[1] == -1
            assert np.all(level.p_s_given_prev[:, 1] == 0.0)
            np.testing.assert_allclose(level.p_s_given_prev.sum(axis=1), 1.0, atol=1e-12)
    assert_same_solution(*results)


# --- invariants on random problems ----------------------------------------------------------


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n_levels=st.integers(1, 3),
    direction=st.sampled_from(list(KLDirection)),
    beta=st.floats(0.0, 60.0),
)
def test_random_problems_give_distributions(seed, n_levels, direction, beta):
    relevance, chain = random_problem(seed, n_levels)
    n = relevance.shape[0]
    result = solve_hib(
        relevance, chain, config=Strict(beta=beta, kl_direction=direction, max_iters=200)
    )
    assert len(result.levels) == n_levels and result.iterations == len(result.objective)
    assert np.all(np.isfinite(result.objective))
    for k, level in enumerate(result.levels):
        assert level.p_s_given_prev.shape == (n, n) and level.assignment.shape == (n,)
        assert level.p_t_given_s.shape == (n, result.relevance[k].shape[1])
        assert np.all(level.p_s_given_prev >= 0)
        np.testing.assert_allclose(level.p_s_given_prev.sum(axis=1), 1.0, atol=1e-9)
        np.testing.assert_allclose(level.p_t_given_s.sum(axis=1), 1.0, atol=1e-9)
        assert level.p_s.sum() == pytest.approx(1.0, abs=1e-9)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), beta=st.floats(0.1, 60.0))
def test_textbook_plain_ib_objective_never_increases(seed, beta):
    relevance, _ = random_problem(seed, 1)
    result = solve_hib(
        relevance, config=Strict(beta=beta, kl_direction=KLDirection.TEXTBOOK, max_iters=300)
    )
    assert np.diff(result.objective).max(initial=0.0) <= 1e-9
    assert result.monotone


def test_paper_direction_objective_can_increase():
    """Finding: the paper's "the objective is non-increasing" (docs/hib.md) fails for the paper's KL direction.

    The paper's update is not a coordinate descent on the objective, so it can rise, even for
    n = 1; this problem (from a random search) rises by ~1.7e-4. The textbook direction on the
    same problem decreases, as Blahut-Arimoto must. Hence convergence is tested on |change|.
    """
    rng = np.random.default_rng(1)
    n, width = int(rng.integers(3, 12)), int(rng.integers(2, 6))
    beta = float(rng.uniform(0.5, 30))
    relevance = rng.dirichlet(np.ones(width) * rng.uniform(0.2, 2), size=n)
    paper = solve_hib(relevance, config=Strict(beta=beta, max_iters=300))
    assert not paper.monotone and np.diff(paper.objective).max() > 1e-5
    assert paper.converged
    textbook = solve_hib(
        relevance, config=Strict(beta=beta, kl_direction=KLDirection.TEXTBOOK, max_iters=300)
    )
    assert textbook.monotone


# --- n = 1 is the plain Information Bottleneck ----------------------------------------------


def plain_ib(relevance, p_x, beta, direction, min_iters=10, max_iters=1000, tol=1e-8):
    """Tishby's iterative IB written directly (dense N x N, Kronecker start), for comparison."""
    n = relevance.shape[0]
    maps = np.eye(n)
    log_q_x = safe_log(relevance)
    trace = []
    for iteration in range(1, max_iters + 1):
        mass = p_x @ maps
        q_c = (maps * p_x[:, None]).T @ relevance / np.maximum(mass, 1e-300)[:, None]
        if direction is KLDirection.PAPER:
            kl = np.sum(xlogy(q_c, q_c), axis=1)[None, :] - log_q_x @ q_c.T
        else:
            kl = np.sum(xlogy(relevance, relevance), axis=1)[:, None] - relevance @ safe_log(q_c).T
        with np.errstate(divide="ignore"):
            logits = np.log(mass)[None, :] - beta * kl
        maps = np.exp(logits - logits.max(axis=1, keepdims=True))
        maps /= maps.sum(axis=1, keepdims=True)
        mass = p_x @ maps
        joint = (maps * p_x[:, None]).T @ relevance
        p_t = p_x @ relevance
        i_xs = np.sum(xlogy(p_x[:, None] * maps, maps / np.where(mass > 0, mass, 1.0)[None, :]))
        i_ts = np.sum(xlogy(joint, joint / np.maximum(np.outer(mass, p_t), 1e-300)))
        trace.append(i_xs - beta * i_ts)
        if iteration >= max(min_iters, 2) and abs(trace[-2] - trace[-1]) < tol:
            break
    return maps, np.array(trace)


@pytest.mark.parametrize("direction", list(KLDirection))
@pytest.mark.parametrize("seed", [0, 1, 2, 7])
def test_one_level_agrees_with_direct_plain_ib(direction, seed):
    relevance, _ = random_problem(seed, 1)
    p_x = np.random.default_rng(seed).dirichlet(np.full(relevance.shape[0], 3.0))
    beta = 4.0 + seed
    maps, trace = plain_ib(relevance, p_x, beta, direction)
    for merge in (True, False):
        result = solve_hib(
            relevance,
            p_x=p_x,
            config=Strict(beta=beta, kl_direction=direction, merge_copies=merge),
        )
        np.testing.assert_allclose(result.objective, trace, atol=1e-10, rtol=0)
        np.testing.assert_allclose(result.levels[0].p_s_given_prev, maps, atol=1e-8, rtol=0)


# --- copy merging is a speed-up only --------------------------------------------------------


@pytest.mark.parametrize("direction", list(KLDirection))
@pytest.mark.parametrize("seed", [0, 4, 11, 12, 21, 29])
def test_merging_copies_does_not_change_random_results(seed, direction):
    relevance, chain = random_problem(seed)
    config = Strict(beta=15, kl_direction=direction)
    merged = solve_hib(relevance, chain, config=config)
    plain = solve_hib(
        relevance, chain, config=Strict(beta=15, kl_direction=direction, merge_copies=False)
    )
    assert_same_solution(merged, plain)


@pytest.mark.parametrize("seed", [0, 4, 21])
def test_exact_copies_agree_up_to_their_split(seed):
    """With duplicated inputs, merging keeps copy clusters exact copies with the exact split.

    Without merging, identical columns pick up different rounding and the split between copies
    (a neutral direction of the update) drifts, by up to ~4e-7 on one machine and ~4e-6 on
    another (OpenBLAS picks its kernels per CPU, so the rounding differs); everything that does
    not tell copies apart agrees, and argmax among exact copies is a tie.
    """
    relevance, chain = random_problem(seed)
    relevance = np.vstack([relevance, relevance[:2]])
    n = relevance.shape[0]
    merged = solve_hib(relevance, chain, config=Strict(beta=15))
    plain = solve_hib(relevance, chain, config=Strict(beta=15, merge_copies=False))
    assert merged.iterations == plain.iterations
    level_m = merged.levels[0]
    np.testing.assert_array_equal(level_m.p_s_given_prev[0], level_m.p_s_given_prev[n - 2])
    assert level_m.group[0] == level_m.group[n - 2]
    assert level_m.share[0] == pytest.approx(0.5, abs=1e-15)
    for a, b in zip(merged.levels, plain.levels, strict=True):
        copies = np.eye(a.n_active)[np.maximum(a.group, 0)] * (a.group >= 0)[:, None]
        # Copy inputs' rows drift too without merging (up to ~1e-8 on some CPUs' kernels).
        np.testing.assert_allclose(a.p_s_given_prev @ copies, b.p_s_given_prev @ copies, atol=1e-7)
        np.testing.assert_allclose(
            a.p_t_given_s[a.assignment], b.p_t_given_s[b.assignment], atol=2e-5
        )


def test_merging_copies_does_not_change_realistic_results():
    relevance, chain = realistic_problem()
    merged = solve_hib(relevance, chain, config=Strict(beta=10))
    plain = solve_hib(relevance, chain, config=Strict(beta=10, merge_copies=False))
    assert merged.levels[0].n_active < relevance.shape[0]  # merging did happen
    assert_same_solution(merged, plain)
    assert np.abs(merged.objective - plain.objective).max() < 1e-10


# --- validation -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("relevance", "chain", "p_x", "message"),
    [
        ([[0.5, 0.4], [0.5, 0.5]], [], None, "row 0 sums to"),
        ([[1.2, -0.2], [0.5, 0.5]], [], None, "negative"),
        ([[0.5, 0.5], [0.5, 0.5]], [[[1.0, 0.0], [0.0, 1.0], [0.5, 0.5]]], None, "expected 2 rows"),
        ([[np.nan, 0.5], [0.5, 0.5]], [], None, "NaN"),
        ([[0.5, 0.5], [0.5, 0.5]], [[[np.nan, 1.0], [0.0, 1.0]]], None, "NaN"),
        ([[0.5, 0.5], [0.5, 0.5]], [], [0.5, 0.25, 0.25], "p_x has shape"),
        ([[0.5, 0.5], [0.5, 0.5]], [], [1.5, -0.5], "p_x must be"),
        ([0.5, 0.5], [], None, "2-D"),
    ],
)
def test_malformed_problems_raise_one_line_errors(relevance, chain, p_x, message):
    with pytest.raises(AshitaError, match=message) as info:
        solve_hib(np.array(relevance), [np.array(c) for c in chain], p_x)
    assert "\n" not in str(info.value)


def test_bad_config_is_rejected():
    with pytest.raises(AshitaError, match="beta"):
        HIBConfig(beta=-1.0)
    with pytest.raises(AshitaError, match="min_iters"):
        HIBConfig(min_iters=5, max_iters=2)


def test_literal_stop_rule_halts_at_the_first_rise():
    rng = np.random.default_rng(3)
    relevance = rng.dirichlet(np.full(4, 0.5), size=12)
    stationary = solve_hib(relevance, (), config=Strict(beta=15.0))
    literal = solve_hib(relevance, (), config=Strict(beta=15.0, stop_when_not_decreasing=True))
    # On this problem the paper-direction objective rises, so the literal rule stops at min_iters
    # while |change| < tol needs 164 iterations.
    assert not stationary.monotone
    assert literal.iterations == 10 < stationary.iterations == 164
    assert np.diff(literal.objective)[-1] > -1e-8  # it stopped because the objective did not fall


# --- the settled stopping rule (default) ------------------------------------------------------


def composed_labels(result) -> np.ndarray:
    """(levels, N): each primitive's cluster at every level through the hard assignments."""
    path, out = np.arange(result.levels[0].member_group.shape[0]), []
    for level in result.levels:
        path = level.assignment[path]
        out.append(path)
    return np.array(out)


def partition_agreement(a: np.ndarray, b: np.ndarray) -> float:
    """Fraction of points whose cluster in `a`, mapped to the `b` cluster holding most of its
    points, is their cluster in `b`, at every level."""
    ok = np.ones(a.shape[1], dtype=bool)
    for la, lb in zip(a, b, strict=True):
        for cluster in np.unique(la):
            members = la == cluster
            ok[members] &= lb[members] == np.bincount(lb[members]).argmax()
    return float(ok.mean())


def test_settled_rule_stops_early_with_nearly_the_strict_partitions():
    # Small noisy problems drift slowly (the strict rule often runs to max_iters on them); on the
    # benchmark's problems (benchmarks/hib_scaling.py) the partitions agree on all points.
    agreements = []
    for seed in range(4):
        relevance, chain = realistic_problem(n=100, seed=seed)
        strict = solve_hib(relevance, chain, config=Strict(beta=10))
        for config in (
            HIBConfig(beta=10),
            HIBConfig(beta=10, precision=Precision.FLOAT64, merge_tol=1e-12),
        ):
            settled = solve_hib(relevance, chain, config=config)
            assert settled.converged and settled.iterations < strict.iterations
            assert abs(settled.objective[-1] - settled.objective[-2]) < config.settle_tol
            agreements.append(
                partition_agreement(composed_labels(settled), composed_labels(strict))
            )
    assert min(agreements) >= 0.95 and np.mean(agreements) >= 0.98


def test_settled_defaults_follow_the_rule():
    assert HIBConfig().effective_float32 and HIBConfig().effective_merge_tol == 1e-4
    assert not Strict().effective_float32 and Strict().effective_merge_tol == 1e-12


def test_assignment_from_the_active_form_is_the_dense_argmax():
    relevance, chain = realistic_problem(n=90, seed=4)
    for config in (HIBConfig(beta=10), Strict(beta=10), Strict(beta=10, max_iters=12)):
        for level in solve_hib(relevance, chain, config=config).levels:
            np.testing.assert_array_equal(level.assignment, np.argmax(level.p_s_given_prev, axis=1))


def test_settle_settings_are_checked():
    with pytest.raises(AshitaError):
        HIBConfig(settle_iters=0)
    with pytest.raises(AshitaError):
        HIBConfig(settle_tol=-1.0)


# --- sparse maps (float32 logits, large problems) -----------------------------------------------


def _spy(monkeypatch, owner, name, record):
    """Wrap `owner.name` so that `record(self, result, *args)` sees every call (the paths these
    tests compare must really run, not quietly fall back to the dense baseline)."""
    original = getattr(owner, name)

    def wrapped(self, *args, **kwargs):
        result = original(self, *args, **kwargs)
        record(self, result, *args)
        return result

    monkeypatch.setattr(owner, name, wrapped)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_sparse_maps_give_the_dense_float32_solution(monkeypatch, seed):
    import ashita.ib.hib as hib

    relevance, chain = realistic_problem(n=150, seed=seed)
    monkeypatch.setattr(hib, "FLOAT32_MIN_ELEMS", 0)  # every map's values in float32
    dense = solve_hib(relevance, chain, config=HIBConfig(beta=10))
    monkeypatch.setattr(hib, "SPARSE_MIN_ELEMS", 0)  # every map sparse, every update full
    monkeypatch.setattr(hib, "DENSE_FRACTION", 1.0)
    sparse_updates = []
    _spy(
        monkeypatch, hib._State, "_update_sparse", lambda st, made, *a: sparse_updates.append(made)
    )
    default_floor = solve_hib(relevance, chain, config=HIBConfig(beta=10))
    assert any(sparse_updates)  # the sparse path ran
    # With the dense update's floor (exp(-80)) the sparse map holds exactly its nonzeros: the
    # same entries, summed in another order, so equal up to rounding, same partitions.
    monkeypatch.setattr(hib, "_SPARSE_LOGIT_FLOOR", hib._LOGIT_FLOOR_32)
    monkeypatch.setattr(hib, "_SPARSE_EXP_FLOOR", hib._EXP_FLOOR_32)
    full = solve_hib(relevance, chain, config=HIBConfig(beta=10))
    assert_same_solution(full, dense, atol=1e-9)
    np.testing.assert_allclose(full.objective, dense.objective, atol=1e-9, rtol=0)
    # With the sparse floor (entries below 1e-12 of their row's largest dropped): the partitions.
    assert default_floor.converged
    assert partition_agreement(composed_labels(default_floor), composed_labels(dense)) >= 0.99


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_float32_map_values_keep_the_float64_solution(monkeypatch, seed):
    import ashita.ib.hib as hib

    relevance, chain = realistic_problem(n=150, seed=seed)
    wide = solve_hib(relevance, chain, config=HIBConfig(beta=10))  # small maps: float64 values
    monkeypatch.setattr(hib, "FLOAT32_MIN_ELEMS", 0)
    dtypes = []
    _spy(monkeypatch, hib._State, "update", lambda st, _, k: dtypes.append(st.maps[k].dtype))
    for sparse_min in (1 << 62, 0):  # dense, then sparse float32 maps
        monkeypatch.setattr(hib, "SPARSE_MIN_ELEMS", sparse_min)
        monkeypatch.setattr(hib, "DENSE_FRACTION", 1.0)
        dtypes.clear()
        narrow = solve_hib(relevance, chain, config=HIBConfig(beta=10))
        assert narrow.converged
        assert np.dtype(np.float32) in dtypes  # maps were stored in float32
        for level in narrow.levels:  # outputs are float64, rows still distributions
            assert level.active_p_s_given_prev.dtype == np.float64
            np.testing.assert_allclose(level.p_s_given_prev.sum(axis=1), 1.0, atol=1e-6)
        if sparse_min:
            # Same entries rounded to float32 (2^-24 relative): the same partitions, and the
            # objective within float32 rounding of the float64 maps' one.
            assert narrow.iterations == wide.iterations
            for a, b in zip(narrow.levels, wide.levels, strict=True):
                np.testing.assert_array_equal(a.assignment, b.assignment)
                # p(s) to 5e-5 (measured up to 1.3e-5 with another CPU's OpenBLAS kernels).
                np.testing.assert_allclose(a.p_s, b.p_s, atol=5e-5, rtol=0)
            assert abs(narrow.objective[-1] - wide.objective[-1]) < 1e-4
        assert partition_agreement(composed_labels(narrow), composed_labels(wide)) >= 0.99


def test_float32_maps_meet_float64_operands_in_float64_blocks(monkeypatch):
    from scipy import sparse

    import ashita.ib.hib as hib

    monkeypatch.setattr(hib, "_CAST_BLOCK_ELEMS", 7)  # many blocks
    rng = np.random.default_rng(2)
    probs = rng.dirichlet(np.full(6, 0.2), size=11).astype(np.float32)
    probs[probs < 0.05] = 0
    left, right = rng.normal(size=(3, 11)) * 1e-200, rng.normal(size=(6, 4)) * 1e-200
    exact = probs.astype(np.float64)
    for matrix in (probs, sparse.csr_matrix(probs)):
        # (tiny operands: a float32 product would underflow to 0)
        np.testing.assert_allclose(hib._left_product(left, matrix), left @ exact, rtol=1e-12)
        np.testing.assert_allclose(hib._right_product(matrix, right), exact @ right, rtol=1e-12)
    np.testing.assert_allclose(
        hib._row_plogp(probs), np.sum(hib.xlogy(exact, exact), axis=1), rtol=1e-12
    )


def test_start_merge_merges_copies_with_the_identity_levels_above(monkeypatch):
    import ashita.ib.hib as hib

    relevance, chain = realistic_problem(n=40, seed=1)
    relevance = np.repeat(relevance, 3, axis=0)  # every primitive three times: exact copies
    p_x = np.full(120, 1 / 120)
    levels = hib.chain_relevance(relevance, chain)
    monkeypatch.setattr(hib, "START_MERGE_MIN_ELEMS", 0)
    state = hib._State(levels, chain, p_x, 10.0, KLDirection.PAPER, np.float32)
    state.compact(1, 0.0)
    # Level 1's copies and the clusters they map to above, merged as columns: identities remain.
    assert [state.mass[k].shape[0] for k in (1, 2, 3)] == [40, 40, 40]
    assert state.maps[2] is None and state.maps[3] is None  # (maps[1]: rewritten by update(1))
    for k in (1, 2, 3):
        np.testing.assert_array_equal(state.group[k], np.repeat(np.arange(40), 3))
        np.testing.assert_allclose(state.share[k], 1 / 3)
        np.testing.assert_allclose(state.mass[k], 1 / 40)
        np.testing.assert_allclose(state.q[k], levels[k - 1][::3], atol=1e-15)
    # Small problems and the strict rule (float64) keep the old start: nothing merged.
    for size, dtype in ((120 * 120 + 1, np.float32), (0, np.float64)):
        monkeypatch.setattr(hib, "START_MERGE_MIN_ELEMS", size)
        state = hib._State(levels, chain, p_x, 10.0, KLDirection.PAPER, dtype)
        state.compact(1, 0.0)
        assert state.mass[1].shape[0] == 120


@pytest.mark.parametrize("seed", [0, 3])  # (with exact copies only, seeds 1-2 run to max_iters)
def test_start_merge_keeps_the_solution(monkeypatch, seed):
    import ashita.ib.hib as hib

    relevance, chain = realistic_problem(n=60, seed=seed)
    copies = np.repeat(relevance, 2, axis=0)
    monkeypatch.setattr(hib, "START_MERGE_MIN_ELEMS", 1 << 62)
    exact_later = solve_hib(copies, chain, config=HIBConfig(beta=10, merge_tol=0.0))
    later = solve_hib(relevance, chain, config=HIBConfig(beta=10))
    monkeypatch.setattr(hib, "START_MERGE_MIN_ELEMS", 0)
    # Exact copies only: merged at the start instead of one iteration later, the same solution
    # (float32 logits: sums in another order round differently; masses within 1e-5, the
    # objective within the settle tolerance).
    exact_early = solve_hib(copies, chain, config=HIBConfig(beta=10, merge_tol=0.0))
    assert exact_early.converged and exact_early.iterations == exact_later.iterations
    for a, b in zip(exact_early.levels, exact_later.levels, strict=True):
        np.testing.assert_array_equal(a.assignment, b.assignment)
        np.testing.assert_allclose(a.p_s, b.p_s, atol=1e-5, rtol=0)
    np.testing.assert_allclose(exact_early.objective, exact_later.objective, atol=1e-4, rtol=0)
    # Near-copies (merge_tol 1e-4, the default): the partitions.
    early = solve_hib(relevance, chain, config=HIBConfig(beta=10))
    assert early.converged
    assert partition_agreement(composed_labels(early), composed_labels(later)) >= 0.99


def test_candidate_restricted_updates_keep_the_partitions(monkeypatch):
    import ashita.ib.hib as hib

    relevance, chain = realistic_problem(n=150, seed=3)
    dense = solve_hib(relevance, chain, config=HIBConfig(beta=10))
    monkeypatch.setattr(hib, "SPARSE_MIN_ELEMS", 0)
    monkeypatch.setattr(hib, "DENSE_FRACTION", 1.0)
    monkeypatch.setattr(hib, "FULL_UPDATE_ELEMS", 150 * 60)  # the first iterations: candidates only
    monkeypatch.setattr(hib, "_CANDIDATE_ROWS", 16)
    calls = []
    _spy(monkeypatch, hib._Support, "candidates", lambda sup, out, *a: calls.append(out.size))
    restricted = solve_hib(relevance, chain, config=HIBConfig(beta=10))
    assert calls  # updates were restricted to candidate clusters
    assert restricted.converged
    assert partition_agreement(composed_labels(restricted), composed_labels(dense)) >= 0.99
    for level in restricted.levels:
        np.testing.assert_allclose(level.p_s_given_prev.sum(axis=1), 1.0, atol=1e-9)


def test_a_sparse_map_buries_dying_clusters_like_a_dense_one():
    from scipy import sparse

    import ashita.ib.hib as hib

    rng = np.random.default_rng(5)
    probs = rng.dirichlet(np.full(7, 0.3), size=9)
    probs[4] = [0.5, 0.5, 0, 0, 0, 0, 0]  # feeds only dying clusters: gets the prior
    mass_below = rng.dirichlet(np.ones(9))
    dying = np.zeros(7, dtype=bool)
    dying[[0, 1]] = True
    states = []
    for matrix in (probs.copy(), sparse.csr_matrix(probs)):
        state = hib._State(
            (rng.dirichlet(np.ones(3), size=9),), [], mass_below, 10.0, KLDirection.PAPER
        )
        state.maps[1] = matrix
        state.mass[1] = mass_below @ probs
        state.bury(1, dying)
        states.append(state)
    dense_state, sparse_state = states
    np.testing.assert_allclose(sparse_state.maps[1].toarray(), dense_state.maps[1], atol=1e-15)
    np.testing.assert_allclose(sparse_state.mass[1], dense_state.mass[1], atol=1e-15)
    np.testing.assert_allclose(sparse_state.row_plogp[1], dense_state.row_plogp[1], atol=1e-15)
