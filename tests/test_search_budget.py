"""The search budget (evonav.search.budget, params ``search``): with ``budget: equal`` each
reward-design method's schedule spends at most the budget and within one training of it (Eureka's
and CARD's counts derived at the stage door, EvoNav's checked), ``published`` keeps the counts the
params state, bad values are refused with a clear message, and a Eureka run under a derived
schedule asks for and trains exactly what it says."""

from __future__ import annotations

import copy

import pytest

from evonav.params import load_preset
from evonav.search import budget as B
from evonav.stages import card, eureka


def _with(p: dict, **search) -> dict:
    q = copy.deepcopy(p)
    q["search"] = {**q["search"], **search}
    return q


@pytest.fixture(scope="module")
def laptop() -> dict:
    """The laptop preset with the Stage III recipe the committed laptop results were made with
    (issue 26: K3 800,000 of ``ppo_laptop`` at 5 humans; budget 4,483,072), and the Stage II
    schedule of then (the A2C proxy, 8 x 4 x 40,000): the arithmetic below is pinned on it,
    independent of today's preset recipe (tested separately below)."""
    p = load_preset("laptop")
    p["stage3"].update(train_steps=800_000, algo="ppo_laptop", human_num=5, crowd=None)
    p["stage2"].update(train_steps=40_000, algo="a2c_proxy", policy="proxy_a2c", human_num=5,
                       crowd=None, rounds=4, horizon_steps=100)
    p["search"]["budget_env_steps"] = 4_483_072
    return p


# ----------------------------------------------------------------------------- equal budget

@pytest.mark.parametrize("budget", [800_768, 1_000_000, 3_999_999, 4_483_072, 4_800_000,
                                    12_345_678, 64_000_000])
def test_equal_budget_spends_at_most_the_budget_within_one_training(laptop, budget):
    p = _with(laptop, budget="equal", budget_env_steps=budget)
    for make in (B.eureka_schedule, B.card_schedule):
        s = make(p)
        assert s.mode == "equal" and s.budget_env_steps == budget
        assert s.env_steps <= budget, (s.method, s)
        assert s.env_steps > budget - s.unit_env_steps, (s.method, s)
        assert s.env_steps == s.candidates * s.unit_env_steps
    # the typed configs built at the stages' doors run exactly that many trainings
    e, c = eureka.config_from_params(p), card.config_from_params(p)
    asked = [e.samples_in(i) for i in range(e.iterations)]
    assert sum(asked) == B.eureka_schedule(p).candidates and min(asked) >= 1
    assert e.samples <= laptop["eureka"]["samples"]  # K per request kept (or fewer if n < K)
    assert c.iterations == B.card_schedule(p).candidates


def test_per_training_recipe_is_stage3s_times_its_seeds(laptop):
    """A training counts K3 x the training seeds; with 2 seeds the count halves."""
    p = _with(laptop, budget="equal", budget_env_steps=4_483_072)
    p["stage3"]["train_seeds"] = [0, 1]
    s = B.card_schedule(p)
    assert s.unit_env_steps == 1_601_536 and s.candidates == 2 and s.trainings == 4
    assert s.env_steps == 3_203_072


@pytest.mark.parametrize("name, eureka_loop, card_its, budget", [
    ("laptop", (3, 2, 2), 6, 12_017_664),  # Stage II 8 x 1 x 501,760 + Stage III 2 x 2 x 2,000,896
    ("smoke", (2, 2, 2), 4, 26_176),       # Stage II 2 x 2 x 400 + Stage III 2 x 2 x 6,144
    ("paper", (2, 16, 9), 25, 760_983_040),  # 8 x 16 x 320,000 + 8 x 3 x 3 x 10,000,320
    ("workstation", (3, 4, 4), 12, 77_127_680),  # 8 x 8 x 80,000 + 4 x 3 x 2 x 3,000,320
])
def test_preset_budgets_are_evonavs_own_schedule(name, eureka_loop, card_its, budget):
    p = load_preset(name)
    assert p["search"]["budget"] == "equal"
    ev = B.check_evonav(p)
    assert ev.env_steps == budget == p["search"]["budget_env_steps"]
    # null = EvoNav's schedule: the same budget
    assert B.search_budget(_with(p, budget_env_steps=None)).env_steps == budget
    e = eureka.config_from_params(p)
    assert (e.iterations, e.samples, e.last_samples or e.samples) == eureka_loop
    assert card.config_from_params(p).iterations == card_its


def test_a_training_takes_whole_rollouts(repo_root, laptop):
    """K rounds up to whole rollouts of the algorithm, as the trainings record it: the laptop
    schedule's parts are the env-steps the committed laptop run's Stage II / III and Eureka /
    CARD searches recorded (docs/results/laptop, a published-protocol run)."""
    import json

    assert B.env_steps_per_training(800_000, "ppo_laptop") == 782 * 1024
    assert B.env_steps_per_training(40_000, "a2c_proxy") == 40_000
    assert B.env_steps_per_training(10**7, "ppo_paper") == 20_834 * 480
    assert B.env_steps_per_training(3_000_000, "ppo_crowd_e2") == 1_465 * 2_048
    p = laptop
    res = repo_root / "docs/results/laptop"
    rec = {k: json.loads((res / f"metrics_{k}_random.json").read_text())["env_steps"]
           for k in ("stage3", "eureka", "card")}
    pub = B.schedules(p, "published")
    assert pub["EvoNav"].parts["Stage III"] == rec["stage3"]
    assert (pub["Eureka"].env_steps, pub["CARD"].env_steps) == (rec["eureka"], rec["card"])


def test_evonav_must_fit_the_budget_within_one_stage3_training(laptop):
    s = B.check_evonav(laptop)
    assert s.parts == {"Stage II": 1_280_000, "Stage III": 3_203_072}
    B.check_evonav(_with(laptop, budget_env_steps=4_483_072 + 800_767))  # within one training
    with pytest.raises(ValueError, match=r"EvoNav's Stage II \+ III schedule is 4,483,072"):
        B.check_evonav(_with(laptop, budget_env_steps=4_000_000))  # EvoNav would overspend
    with pytest.raises(ValueError, match="within one Stage III training"):
        B.check_evonav(_with(laptop, budget_env_steps=4_483_072 + 800_768))  # it would underspend
    # published: EvoNav's schedule is not held to the budget
    assert B.check_evonav(_with(laptop, budget="published", budget_env_steps=1)).env_steps == 4_483_072


# ----------------------------------------------------------------------------- published

def test_published_mode_keeps_the_stated_counts(laptop):
    p = _with(laptop, budget="published")
    e, c = eureka.config_from_params(p), card.config_from_params(p)
    assert (e.iterations, e.samples, e.last_samples, c.iterations) == (
        laptop["eureka"]["iterations"], laptop["eureka"]["samples"], None,
        laptop["card"]["iterations"])
    s = B.eureka_schedule(p)
    assert s.loop == {} and s.candidates == 4 and s.env_steps == 3_203_072
    assert B.card_schedule(p).env_steps == 1_601_536
    assert "published" in s.to_dict()["label"]
    # no search group at all = published (params from before the group existed)
    old = {k: v for k, v in p.items() if k != "search"}
    assert eureka.config_from_params(old) == e and card.config_from_params(old) == c
    # the loop's fingerprint is the one it had before last_samples existed
    assert "last_samples" not in e.fingerprint()


def test_both_readings_from_one_params(laptop):
    eq, pub = B.schedules(laptop, "equal"), B.schedules(laptop, "published")
    assert eq["EvoNav"].env_steps == pub["EvoNav"].env_steps == 4_483_072
    assert (eq["Eureka"].env_steps, eq["CARD"].env_steps) == (4_003_840, 4_003_840)
    assert (pub["Eureka"].env_steps, pub["CARD"].env_steps) == (3_203_072, 1_601_536)


# ----------------------------------------------------------------------------- validation

@pytest.mark.parametrize("search, message", [
    ({"budget": "equal", "budget_env_steps": -5}, "positive whole number of env-steps, got -5"),
    ({"budget": "equal", "budget_env_steps": 0}, "positive whole number"),
    ({"budget": "equal", "budget_env_steps": 1.5}, "positive whole number"),
    ({"budget": "equal", "budget_env_steps": True}, "positive whole number"),
    ({"budget": "equal", "budget_env_steps": "lots"}, "positive whole number"),
    ({"budget": "fair", "budget_env_steps": 100}, r"search.budget must be one of \['equal', 'published'\], got 'fair'"),
    ({"budget": "equal", "budget_env_step": 100}, r"unknown keys \['budget_env_step'\]"),
])
def test_bad_search_params_are_refused_clearly(laptop, search, message):
    p = copy.deepcopy(laptop)
    p["search"] = search
    with pytest.raises(ValueError, match=message):
        eureka.config_from_params(p)


def test_budget_below_one_training_is_refused(laptop):
    p = _with(laptop, budget="equal", budget_env_steps=799_999)
    for make in (eureka.config_from_params, card.config_from_params):
        with pytest.raises(ValueError, match="less than one (Eureka|CARD) training"):
            make(p)


def test_an_integral_float_budget_is_accepted(laptop):
    assert B.search_budget(_with(laptop, budget_env_steps=4.48e6)).env_steps == 4_480_000


# ----------------------------------------------------------------------------- a run

def test_eureka_run_asks_and_trains_the_derived_schedule(tmp_path):
    """The loop asks for K, K, ..., rest samples and trains each once: its costs fill the
    budget to within one training (fake training and designer answers)."""
    from evonav.search.eureka import EurekaSearch
    from tests.test_baselines import TCFG, code, fake_train, no_smoke_checker

    class Chat:
        model = "scripted"

        def __init__(self) -> None:
            self.asked: list[int] = []

        def ask(self, msgs, n, key=None, tags=None):
            from types import SimpleNamespace

            self.asked.append(n)
            return [SimpleNamespace(text=code(0.1 * (j + 1))) for j in range(n)]

    p = {"search": {"budget": "equal", "budget_env_steps": 730},
         "stage3": {"train_steps": TCFG.train_steps, "train_seeds": [0],
                    "algo": {"preset": "ppo_laptop", "num_envs": 4, "n_steps": 25}},  # rollout 100
         "eureka": {"iterations": 9, "samples": 3}}
    cfg = eureka.config_from_params(p)
    assert (cfg.iterations, cfg.samples, cfg.last_samples) == (3, 3, 1)
    chat = Chat()
    s = EurekaSearch(cfg, TCFG, chat, tmp_path, checker=no_smoke_checker(), train=fake_train)
    s.run()
    assert chat.asked == [3, 3, 1]
    spent = sum(c["env_steps"] for c in s.costs)
    assert spent == 700 and 730 - 100 < spent <= 730
