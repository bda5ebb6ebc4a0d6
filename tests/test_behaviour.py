"""Stage ``behaviour``: the scenario selection rule on hand-built outcome tables, and the stage on
tiny inputs (the committed trained policy as both learned models; one recording altered so the
outcomes differ), with a missing EvoNav run."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pandas as pd
import pytest

from evonav.params import load_preset
from evonav.report.behaviour import scan_metrics, select_scenarios

FIXTURE = Path(__file__).parent / "fixtures" / "trained_laptop_H5.zip"


def _scan(a: list[str], b: list[str], seeds: list[int]) -> pd.DataFrame:
    rows = [{"seed": s, "policy": "A", "outcome": o} for s, o in zip(seeds, a)]
    rows += [{"seed": s, "policy": "B", "outcome": o} for s, o in zip(seeds, b)]
    return pd.DataFrame(rows)


SEEDS = [10, 11, 12, 13, 14, 15, 16, 17]
A = ["success", "success", "collision", "success", "timeout", "success", "success", "collision"]
B = ["success", "collision", "collision", "success", "success", "success", "timeout", "collision"]
# differing in manifest order: 11, 14, 16


def test_differing_first_in_manifest_order_then_seeded_random():
    ch = select_scenarios(_scan(A, B, SEEDS), SEEDS, "A", "B", differing=2, random=3, seed=7)
    assert list(ch["kind"]) == ["differ", "differ", "random", "random", "random"]
    assert list(ch["seed"][:2]) == [11, 14]
    assert list(ch["order"]) == [0, 1, 2, 3, 4]
    rest = list(ch["seed"][2:])
    assert len(set(ch["seed"])) == len(ch) and not {11, 14} & set(rest)
    assert rest == sorted(rest, key=SEEDS.index)  # listed in manifest order
    again = select_scenarios(_scan(A, B, SEEDS), SEEDS, "A", "B", differing=2, random=3, seed=7)
    pd.testing.assert_frame_equal(ch, again)  # deterministic
    other = [select_scenarios(_scan(A, B, SEEDS), SEEDS, "A", "B", differing=2, random=3,
                              seed=s)["seed"].tolist()[2:] for s in range(6)]
    assert len({tuple(o) for o in other}) > 1  # the draw depends on the seed
    assert "A: success, B: collision" in ch["reason"].iloc[0]


def test_row_order_of_the_table_does_not_matter():
    scan = _scan(A, B, SEEDS)
    shuffled = scan.sample(frac=1.0, random_state=3)
    pd.testing.assert_frame_equal(
        select_scenarios(scan, SEEDS, "A", "B", differing=3, random=2, seed=1),
        select_scenarios(shuffled, SEEDS, "A", "B", differing=3, random=2, seed=1))


def test_fewer_available_than_asked_and_no_duplicates():
    ch = select_scenarios(_scan(A, B, SEEDS), SEEDS, "A", "B", differing=10, random=10, seed=0)
    assert list(ch["seed"][:3]) == [11, 14, 16] and (ch["kind"] == "differ").sum() == 3
    assert sorted(ch["seed"]) == sorted(SEEDS)  # everything, once
    none = select_scenarios(_scan(A, A, SEEDS), SEEDS, "A", "B", differing=2, random=0, seed=0)
    assert len(none) == 0


def test_one_policy_missing_takes_the_first_scenarios():
    scan = _scan(A, B, SEEDS)
    scan = scan[scan["policy"] == "A"]
    ch = select_scenarios(scan, SEEDS, "A", "B", differing=2, random=1, seed=0,
                          labels={"B": "EvoNav"})
    assert list(ch["kind"]) == ["first", "first", "random"]
    assert list(ch["seed"][:2]) == [10, 11] and ch["seed"].iloc[2] not in (10, 11)
    assert "EvoNav missing" in ch["reason"].iloc[0]
    with pytest.raises(ValueError):
        select_scenarios(scan, SEEDS, "A", "B", differing=-1, random=0)


def test_scan_metrics():
    m = scan_metrics(_scan(A, B, SEEDS), SEEDS, "A", "B")
    assert m["scanned"] == 8 and m["differ_count"] == 3 and m["differ_fraction"] == 0.375
    assert m["SR.A"] == 0.625 and m["SR.B"] == 0.5 and m["CR.B"] == 0.375
    assert m["only_success.A"] == 2 and m["only_success.B"] == 1  # 11, 16 vs 14


# ------------------------------------------------------------------------- stage on tiny inputs
def _learned(root: Path, tidy_rel: str, key: str, label: str, recorded: list[str] | None,
             seeds: list[int]) -> None:
    folder = root / "out" / "runs" / key
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copy2(FIXTURE, folder / "model.zip")
    if recorded is not None:
        pd.DataFrame({"seed": seeds, "setting": "random", "H": 5, "outcome": recorded,
                      "time_s": 1.0, "path_length_m": 2.0, "min_dist_m": 0.5,
                      "itr_pct": 0.0}).to_csv(
            folder / "episodes.csv", index=False)
    t = root / tidy_rel
    t.parent.mkdir(parents=True, exist_ok=True)
    pd.DataFrame([{"method": key, "label": label, "setting": "random", "H": 5, "train_seed": s,
                   "ok": True, "policy": "crowdnav_laptop", "run_key": f"k{key}{s}",
                   "run_folder": str(folder.relative_to(root))} for s in (1000, 1001)]).to_csv(
        t, index=False)


def _params(**beh) -> dict:
    p = load_preset("smoke")
    p["sim"]["time_limit"] = 12.0  # episodes of <= 48 steps keep the test fast
    p["behaviour"] = {"setting": "random", "human_num": 5, "train_seed": 1000, "scan": 2,
                      "compare": ["crowdnav", "evonav"],
                      "policies": ["crowdnav", "evonav", "orca"], "differing": 1, "random": 1,
                      "seed": 0, "gifs": 1, **beh}
    return p


def test_stage_draws_differing_scenarios_and_checks_the_recording(tmp_path, monkeypatch):
    from evonav.sim.manifest import make_manifest
    from evonav.stages import behaviour

    monkeypatch.setattr(behaviour, "GIF_STRIDE", 8)  # fewer GIF frames: seconds, same code

    seeds = list(make_manifest("test", 2).seeds)
    _learned(tmp_path, "out/baselines_learned/tidy.csv", "crowdnav", "CrowdNav++", None, seeds)
    # EvoNav's "recording" says every episode collided: a trained policy at H=5 mostly succeeds,
    # so outcomes differ and the re-run does not reproduce the (altered) recording
    _learned(tmp_path, "out/final_evonav/random/tidy.csv", "evonav", "EvoNav",
             ["collision"] * 2, seeds)
    out = tmp_path / "out" / "behaviour"
    res = behaviour.run(_params(), out, root=tmp_path)
    assert res["missing"] == {}
    t = pd.read_csv(out / "behaviour.csv")
    assert set(t["policy"]) == {"crowdnav", "evonav", "orca"} and (t["status"] == "ok").all()
    assert t.groupby("seed")["policy"].nunique().eq(3).all()
    scan = pd.read_csv(out / "behaviour_scan.csv")
    ev = scan[scan["policy"] == "evonav"]
    assert "episodes.csv" in ev["source"].iloc[0] and (ev["outcome"] == "collision").all()
    cn = scan[scan["policy"] == "crowdnav"]
    assert cn["source"].iloc[0].startswith("evaluated here") and len(cn) == 2
    first = t[t["order"] == 0]
    m = json.loads((out / "metrics.json").read_text())
    if (cn["outcome"] != "collision").any():
        assert first["reason"].iloc[0].startswith("outcomes differ")
        row = first.set_index("policy")
        assert row.loc["evonav", "scan_outcome"] == "collision"
        # the same model re-run on the same seed: the two learned rows agree with each other
        assert row.loc["evonav", "outcome"] == row.loc["crowdnav", "outcome"]
        assert m["differ_count"] == int((cn["outcome"] != "collision").sum())
    cnrows = t[t["policy"] == "crowdnav"]
    assert cnrows["reproduced"].astype(bool).all()  # evaluated here: drawn from the scan itself
    assert (t.loc[t["policy"] != "orca", "train_seed"] == 1000).all()
    assert t.loc[t["policy"] == "orca", "train_seed"].isna().all()
    assert {"scanned", "differ_fraction", "SR.CrowdNav++", "SR.EvoNav", "SR.ORCA",
            "reproduced_fraction"} <= set(m)
    for f in ("behaviour.md", "behaviour.tex", "behaviour.png", "behaviour.pdf", "run.json"):
        assert (out / f).is_file(), f
    s0 = int(first["seed"].iloc[0])
    assert {p.name for p in (out / "gifs").iterdir()} == {f"{k}_seed{s0}.gif" for k in
                                                           ("crowdnav", "evonav", "orca")}
    assert json.loads((out / "run.json").read_text())["status"] == "ok"


def test_stage_with_missing_evonav_run_draws_the_rest(tmp_path):
    from evonav.sim.manifest import make_manifest
    from evonav.stages import behaviour

    seeds = list(make_manifest("test", 2).seeds)
    _learned(tmp_path, "out/baselines_learned/tidy.csv", "crowdnav", "CrowdNav++", None, seeds)
    out = tmp_path / "out" / "behaviour"
    res = behaviour.run(_params(gifs=0, train_seed=1001, policies=["crowdnav", "evonav", "orca"]),
                        out, root=tmp_path)
    assert list(res["missing"]) == ["evonav"] and "final_evonav" in res["missing"]["evonav"]
    t = pd.read_csv(out / "behaviour.csv")
    assert (t.loc[t["policy"] == "evonav", "status"] == "missing").all()
    assert (t.loc[t["policy"] != "evonav", "status"] == "ok").all()
    assert t["reason"].str.contains("EvoNav missing").any()
    assert "missing: evonav" in (out / "behaviour.md").read_text()
    m = json.loads((out / "metrics.json").read_text())
    assert m["missing"] == ["evonav"] and m["differ_fraction"] is None
    assert (out / "behaviour.png").is_file() and not (out / "gifs").exists()


def test_missing_seed_and_failed_training_are_reasons(tmp_path):
    from evonav.stages.behaviour import config_from_params, find_learned

    _learned(tmp_path, "out/baselines_learned/tidy.csv", "crowdnav", "CrowdNav++", None, [1])
    cfg = config_from_params(_params(train_seed=7))
    assert "training seed 7" in find_learned(cfg, "crowdnav", tmp_path)
    t = pd.read_csv(tmp_path / "out/baselines_learned/tidy.csv")
    t["ok"] = False
    t.to_csv(tmp_path / "out/baselines_learned/tidy.csv", index=False)
    assert "failed" in find_learned(config_from_params(_params()), "crowdnav", tmp_path)
    with pytest.raises(ValueError, match="compare"):
        config_from_params(_params(compare=["crowdnav", "card"]))
