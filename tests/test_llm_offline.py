"""Offline GP proposer: determinism, validity through the real sandbox, diversity, and that every
operation changes exactly what it reports."""

import random

import pytest

from evonav.llm import CandidateView, Feedback, OpContext, fallback_order
from evonav.llm.errors import ReplayMissError
from evonav.llm.offline import OfflineProposer
from evonav.llm.offline import operators as ops
from evonav.llm.offline.components import BY_CATEGORY, LIBRARY
from evonav.llm.offline.genome import Genome, emit, genome_of, parse_genome
from evonav.llm.offline.transforms import count_tunable_constants, perturb_constants
from evonav.llm.record import ExchangeStore
from evonav.rewards.builtin import CROWDNAV_REWARD_SOURCE, SEED_REWARD_SOURCE

CTX = OpContext(stage="stage1")


def view(p, i, **kw):
    return CandidateView(id=f"c{i}", source=p.source, **kw)


def run_session(prop, seed_source=SEED_REWARD_SOURCE, n=8):
    """A miniature Stage I + II on the proposer; returns every proposal and note."""
    pop = prop.initial_population(seed_source, n, context=CTX)
    views = [view(p, i, score=0.1 * i - 0.2) for i, p in enumerate(pop)]
    note = prop.reflect(views, context=CTX)
    out = list(pop)
    for g in range(2):
        ctx = OpContext(stage="stage1", generation=g)
        out.append(prop.mutate(views[-1], note, context=ctx))
        out.append(prop.crossover(views[-1], views[-2], note, context=ctx))
        out.append(prop.random_restart(context=ctx))
        out.append(prop.refine(views[g], Feedback(score=0.05 + 0.3 * g, best_score=0.5),
                               context=ctx))
        out.append(prop.refine(views[g + 2], Feedback(metrics={"SR": 0.6, "CR": 0.3, "TR": 0.1,
                                                               "ITR": 0.2, "SD": 0.3}),
                               context=ctx))
    return out, note


def test_deterministic_for_a_seed():
    a, na = run_session(OfflineProposer(seed=5))
    b, nb = run_session(OfflineProposer(seed=5))
    c, _ = run_session(OfflineProposer(seed=6))
    assert [p.source for p in a] == [p.source for p in b] and na == nb
    assert [p.notes for p in a] == [p.notes for p in b]
    assert [p.source for p in a] != [p.source for p in c]
    # a per-call seed from the search overrides the call counter
    p1 = OfflineProposer(seed=5).random_restart(context=OpContext(seed=42))
    q = OfflineProposer(seed=5)
    q.random_restart(context=CTX)
    assert q.random_restart(context=OpContext(seed=42)).source == p1.source


def test_population_is_diverse_and_attributed():
    for seed_src in (SEED_REWARD_SOURCE, CROWDNAV_REWARD_SOURCE):
        pop = OfflineProposer(seed=0).initial_population(seed_src, 16, context=CTX)
        assert len({p.source for p in pop}) == 16
        assert all(p.proposer == "offline-expert" and p.operation == "initial" for p in pop)
        assert len({tuple(sorted(p.meta["genome"]["terms"])) for p in pop}) >= 8
    restarts = [OfflineProposer(seed=0).random_restart(context=OpContext(seed=s))
                for s in range(20)]
    assert len({p.source for p in restarts}) == 20


@pytest.mark.timeout(300)
def test_at_least_95_percent_pass_the_sandbox():
    from evonav.rewards.sandbox import SandboxPool

    props, _ = run_session(OfflineProposer(seed=1), n=12)
    props += OfflineProposer(seed=2).initial_population(CROWDNAV_REWARD_SOURCE, 12, context=CTX)
    p = OfflineProposer(seed=3)
    views = [view(x, i, metrics={"SR": 0.5, "CR": 0.2, "TR": 0.3}) for i, x in enumerate(props)]
    props += [p.crossover(views[i], views[-1 - i], "", context=CTX) for i in range(10)]
    props += [p.mutate(views[i], "", context=CTX) for i in range(12, 30)]
    with SandboxPool(workers=1) as pool:
        errors = [pool.smoke_test(x.source) for x in props]
    bad = [(x.notes, e) for x, e in zip(props, errors) if e is not None]
    assert len(props) >= 60
    assert len(bad) <= 0.05 * len(props), bad


# -- operations change what they say ---------------------------------------------------------------

def apply_edits(g: Genome, edits) -> Genome:
    g = g.copy()
    for e in edits:
        op = e["op"]
        if op == "reweight":
            assert g.terms[e["term"]][e["param"]] == e["from"]
            g.terms[e["term"]][e["param"]] = e["to"]
        elif op == "add":
            assert e["term"] not in g.terms
            g.terms[e["term"]] = dict(e["params"])
        elif op == "remove":
            del g.terms[e["term"]]
        elif op == "swap":
            del g.terms[e["from_term"]]
        elif op == "override":
            assert g.override == e["from"]
            g.override = e["to"]
        elif op == "base_weight":
            g.base_w = e["to"]
        elif op == "remove_base":
            g.base = None
        elif op == "base_constants":
            g.base = "<changed>"
    return g


def check_edits(parent_src, prop):
    parent, _ = genome_of(parent_src)
    child = parse_genome(prop.source)
    assert child is not None, "offline output must parse back as a genome"
    want = apply_edits(parent, prop.meta["edits"])
    swapped_in = {e["to_term"] for e in prop.meta["edits"] if e["op"] == "swap"}
    assert {k: v for k, v in child.terms.items() if k not in swapped_in} == want.terms
    assert child.override == want.override and child.base_w == want.base_w
    if want.base == "<changed>":
        assert child.base != parent.base and child.base is not None
    else:
        assert child.base == want.base
    assert prop.source != parent_src
    for e in prop.meta["edits"]:
        assert ops.describe(e) in prop.notes


def test_mutation_changes_exactly_what_it_reports():
    p = OfflineProposer(seed=9)
    pop = p.initial_population(SEED_REWARD_SOURCE, 6, context=CTX)
    kinds = set()
    for k in range(40):
        parent = pop[k % len(pop)]
        m = p.mutate(view(parent, k), "", context=OpContext(seed=k))
        assert len(m.meta["edits"]) == 1 and m.parents == (f"c{k}",)
        check_edits(parent.source, m)
        kinds.add(m.meta["edits"][0]["op"])
    assert {"reweight", "add", "remove", "swap", "base_constants"} <= kinds


def test_mutation_follows_reflection_hints():
    p = OfflineProposer(seed=4)
    parent = p.initial_population(SEED_REWARD_SOURCE, 1, context=CTX)[0]
    assert "intrusion" not in parse_genome(parent.source).terms
    added = sum("intrusion" in parse_genome(p.mutate(view(parent, 0), "prefer: intrusion",
                                                     context=OpContext(seed=s)).source).terms
                for s in range(30))
    assert added >= 10   # guided half of the time, vs 1/15 chance per random add


def test_crossover_takes_safety_from_the_safer_parent():
    p = OfflineProposer(seed=2)
    a = p.random_restart(context=OpContext(seed=1))
    b = p.random_restart(context=OpContext(seed=2))
    ga, gb = parse_genome(a.source), parse_genome(b.source)
    va = CandidateView(id="a", source=a.source, metrics={"SR": 0.7, "CR": 0.30})
    vb = CandidateView(id="b", source=b.source, metrics={"SR": 0.6, "CR": 0.05})   # safer
    x = p.crossover(va, vb, "", context=CTX)
    child = parse_genome(x.source)
    appended = [e for e in x.meta["edits"] if e["op"] != "inherit"]
    if not appended:
        for cat, src in (("safety", gb), ("terminal", gb), ("progress", ga), ("efficiency", ga)):
            want = {t: v for t, v in src.terms.items() if LIBRARY[t].category == cat}
            got = {t: v for t, v in child.terms.items() if LIBRARY[t].category == cat}
            if want:
                assert got == want, cat
    assert "safety/terminal terms from b" in x.notes and x.parents == ("a", "b")


def _weights(g, cat):
    return sum(v["w"] for t, v in g.terms.items() if LIBRARY[t].category == cat)


def test_refine_reacts_to_metrics():
    p = OfflineProposer(seed=0)
    base = p.random_restart(context=OpContext(seed=7))
    g0 = parse_genome(base.source)
    v = view(base, 0)
    coll = parse_genome(p.refine(v, Feedback(metrics={"SR": 0.6, "CR": 0.35, "TR": 0.05}),
                                 context=CTX).source)
    assert _weights(coll, "safety") > _weights(g0, "safety")
    assert coll.terms["collision_penalty"]["w"] > g0.terms["collision_penalty"]["w"]
    slow = p.refine(v, Feedback(metrics={"SR": 0.5, "CR": 0.0, "TR": 0.5}), context=CTX)
    gs = parse_genome(slow.source)
    assert _weights(gs, "progress") > _weights(g0, "progress")
    assert "time_cost" in gs.terms and "TR=0.500" in slow.notes
    if "time_cost" in g0.terms:
        assert gs.terms["time_cost"]["w"] > g0.terms["time_cost"]["w"]
    pct = parse_genome(p.refine(v, Feedback(metrics={"SR": 60, "CR": 35, "TR": 5}),
                                context=CTX).source)     # percent input, same reading
    assert _weights(pct, "safety") > _weights(g0, "safety")
    itr = p.refine(v, Feedback(metrics={"SR": 0.95, "CR": 0.0, "TR": 0.0, "ITR": 0.3}),
                   context=CTX)
    assert "intrusion" in parse_genome(itr.source).terms and "ITR=0.300" in itr.notes
    good = p.refine(v, Feedback(metrics={"SR": 0.99, "CR": 0.0, "TR": 0.01}), context=CTX)
    assert "polish" in good.notes and good.source != base.source


def test_refine_reacts_to_score():
    p = OfflineProposer(seed=0)
    base = p.initial_population(SEED_REWARD_SOURCE, 1, context=CTX)[0]
    g0 = parse_genome(base.source)
    low = p.refine(view(base, 0), Feedback(score=-0.2, best_score=0.4), context=CTX)
    assert "structural" in low.notes
    assert len(parse_genome(low.source).terms) > len(g0.terms)   # a missing category added
    high = p.refine(view(base, 0), Feedback(score=0.6, best_score=0.6), context=CTX)
    assert "local tuning" in high.notes
    check_edits(base.source, high)


def test_reflect_and_rank():
    p = OfflineProposer(seed=0)
    rs = [p.random_restart(context=OpContext(seed=s)) for s in range(8)]
    vs = [view(r, i, score=float(i)) for i, r in enumerate(rs)]
    note = p.reflect(vs, context=CTX)
    hints = ops.parse_hints(note)
    top = [parse_genome(r.source) for r in rs[4:]]
    for t in hints.prefer:
        assert sum(t in g.terms for g in top) >= 1
    assert note.startswith("Offline reflection over 8 candidates; best c7")
    metrics = [{"SR": 0.1 * i, "CR": 0.05} for i in range(8)]
    r = p.rank(vs, metrics, context=CTX)
    assert r.order == fallback_order([v.id for v in vs], metrics) and not r.fallback


def test_record_and_replay(tmp_path):
    rec = OfflineProposer(seed=3, store=ExchangeStore(tmp_path / "llm", "record"))
    a, _ = run_session(rec)
    rep = OfflineProposer(seed=3, store=ExchangeStore(tmp_path / "llm", "replay"))
    b, _ = run_session(rep)
    assert [x.source for x in a] == [x.source for x in b]
    assert all(r.replayed for r in rep.ledger.records)
    assert rec.ledger.usage_summary("operation").loc["refine", "calls"] == 4
    other = OfflineProposer(seed=4, store=ExchangeStore(tmp_path / "llm", "replay"))
    with pytest.raises(ReplayMissError):
        other.random_restart(context=CTX)


# -- genome and transforms -----------------------------------------------------------------------

def test_genome_round_trip_and_edited_code_is_foreign():
    g = Genome()
    for name in LIBRARY:
        g.add(name)
    src = emit(g)
    back = parse_genome(src)
    assert back is not None and back.terms == g.terms
    assert parse_genome(src.replace("goal_progress_w = 2.0", "goal_progress_w = 3.0")) is None
    fg, parsed = genome_of(src.replace("goal_progress_w = 2.0", "goal_progress_w = 3.0"))
    assert not parsed and fg.base is not None and "_base_reward" in fg.base
    seed_g, parsed = genome_of(SEED_REWARD_SOURCE)
    assert not parsed and seed_g.terms == {}
    seed_g.add("intrusion")
    again = parse_genome(emit(seed_g))
    assert again is not None and again.base == seed_g.base
    assert set(BY_CATEGORY) == {"progress", "terminal", "safety", "efficiency"}


def test_perturb_constants_touches_only_tunable_literals():
    src = ("import numpy as np\n\ndef f(inst, traj):\n    w = 10\n    r = 0.6\n"
           "    d = np.linalg.norm(traj[-1] - traj[-2], axis=0)\n"
           "    for k in range(5):\n        d = d + 0\n"
           "    if len(traj) < 3:\n        return -20\n    return w * d ** 2 + r\n")
    assert count_tunable_constants(src) == 3      # 10, 0.6, 20
    new, changes = perturb_constants(src, random.Random(0), prob=1.0)
    assert sorted(abs(c.old) for c in changes) == [0.6, 10.0, 20.0]
    for keep in ("traj[-1]", "traj[-2]", "axis=0", "range(5)", "** 2", "len(traj) < 3"):
        assert keep in new, keep
    assert "return -" in new
    new2, ch2 = perturb_constants(src, random.Random(0), prob=0.0)   # still changes one
    assert len(ch2) == 1 and new2 != src


def test_bad_seed_is_a_clear_error():
    with pytest.raises(ValueError, match="seed reward unusable"):
        OfflineProposer().initial_population("def broken(:\n", 2, context=CTX)
    with pytest.raises(ValueError, match="n must be"):
        OfflineProposer().initial_population(SEED_REWARD_SOURCE, 0, context=CTX)


def test_reflection_accumulates_a_long_term_tally():
    from evonav.llm.offline.feedback import _read_memory
    from evonav.llm.offline.genome import Genome, emit

    def view(i, terms, score):
        g = Genome()
        for t in terms:
            g.add(t)
        return CandidateView(id=f"c{i}", source=emit(g), score=score)

    p = OfflineProposer(seed=0)
    # generation 1: intrusion separates good from bad
    pop1 = [view(0, ["goal_progress", "intrusion"], 0.9), view(1, ["goal_progress", "intrusion"], 0.8),
            view(2, ["goal_progress"], 0.2), view(3, ["goal_progress"], 0.1)]
    n1 = p.reflect(pop1, context=CTX)
    assert "prefer: intrusion" in n1
    # generation 2: nothing separates the halves, yet the earlier lesson is carried on
    pop2 = [view(4, ["goal_progress", "time_cost"], 0.5), view(5, ["goal_progress"], 0.5)]
    n2 = p.reflect(pop2, context=CTX, memory=n1)
    assert "Long-term (2 generations)" in n2 and "kept helping: intrusion" in n2
    assert "intrusion" in next(line for line in n2.splitlines() if line.startswith("prefer:"))
    assert _read_memory(n2)["generations"] == 2
    assert _read_memory(n2)["tally"]["intrusion"] == pytest.approx(1.0)


#: CrowdNav++'s reward constants (terminal +10 / -20, discomfort margin 0.25 m and factor
#: 2.5 = 10 * 0.25, potential factor 2, intrusion 5 * 0.5^(k-1)) and the paper's case-study terms
CROWDNAV_CONSTANTS = {10.0, 20.0, 0.25, 2.5, 2.0, 5.0, 0.5}
PAPER_TERMS = {"proximity_goal", "safety_exp", "path_deviation"}


def test_neutral_library_holds_no_crowdnav_constant_or_paper_term():
    from evonav.llm.offline.components import EXPERT, NEUTRAL, NEUTRAL_RANGES

    assert not PAPER_TERMS & set(NEUTRAL.components)
    defaults = {s.default for c in NEUTRAL.components.values() for s in c.params.values()}
    assert not defaults & CROWDNAV_CONSTANTS, defaults & CROWDNAV_CONSTANTS
    for n, c in NEUTRAL.components.items():
        for p, s in c.params.items():
            assert (s.lo, s.hi) == NEUTRAL_RANGES[n][p] and s.lo < s.default < s.hi
    # the expert library is today's, labelled: it does hold them
    expert_defaults = {s.default for c in EXPERT.components.values() for s in c.params.values()}
    assert CROWDNAV_CONSTANTS <= expert_defaults | {2.5}


def test_neutral_proposer_draws_random_weights_within_ranges():
    from evonav.llm.offline.components import NEUTRAL

    p = OfflineProposer(seed=0, library="neutral")
    assert p.name == "offline-neutral"
    gens = []
    for k in range(12):
        r = p.random_restart(context=OpContext(stage="stage1", seed=k))
        gens.append(parse_genome(r.source))
    from evonav.rewards.builtin import SEED_REWARD_SOURCE

    pop = p.initial_population(SEED_REWARD_SOURCE, 8, context=CTX)
    gens += [parse_genome(x.source) for x in pop]
    vals = []
    for g in gens:
        assert set(g.terms) <= set(NEUTRAL.components), set(g.terms) - set(NEUTRAL.components)
        for t, ps in g.terms.items():
            for k, v in ps.items():
                s = NEUTRAL.components[t].params[k]
                assert s.lo <= v <= s.hi
                vals.append(v)
    assert len(set(vals)) > 0.8 * len(vals), "weights are drawn, not defaults"
    assert sum(v in CROWDNAV_CONSTANTS for v in vals) <= 2, "only chance coincidences"
    # mutation/refinement stay inside the neutral library
    v = CandidateView(id="a", source=pop[1].source, score=0.3)
    for k in range(10):
        ctx = OpContext(stage="stage1", seed=100 + k)
        for prop in (p.mutate(v, "prefer: safety_exp, path_deviation", context=ctx),
                     p.refine(v, Feedback(metrics={"SR": 0.3, "CR": 0.6, "TR": 0.1}), context=ctx)):
            assert not PAPER_TERMS & set(parse_genome(prop.source).terms)


def test_library_param_selects_and_labels_the_library():
    from evonav.llm.factory import make_proposer

    n = make_proposer({"llm": {"proposer": "offline", "offline_library": "neutral"}}, None)
    e = make_proposer({"llm": {"proposer": "offline"}}, None)
    assert (n.name, n.library, e.name, e.library) == ("offline-neutral", "neutral",
                                                      "offline-expert", "expert")
    with pytest.raises(ValueError, match="unknown offline library"):
        make_proposer({"llm": {"proposer": "offline", "offline_library": "magic"}}, None)
