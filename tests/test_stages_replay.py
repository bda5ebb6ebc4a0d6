"""Stage-level provenance: a Stage I run replayed from its recorded transcript (no proposer
calls) reproduces it exactly, and switching llm.mode does not clear a resumable folder."""

from __future__ import annotations

import json

import pytest

from evonav.data.collect import collect_dataset
from evonav.params import load_preset
from evonav.stages import stage1
from evonav.stages._common import fingerprint


@pytest.fixture(scope="module")
def params(tmp_path_factory):
    folder = tmp_path_factory.mktemp("data")
    collect_dataset("random", 4, 10).save(folder)
    p = load_preset("smoke")
    p["stage1"] = dict(p["stage1"], dataset=str(folder), population=4, generations=2)
    return p


def _ranking(outdir):
    return [(r["id"], r["digest"], r["score"]) for r in
            json.loads((outdir / "population.json").read_text())["ranking"]]


def test_replayed_stage1_is_identical(params, tmp_path):
    rec = tmp_path / "recorded"
    stage1.run(params, rec)
    assert list((rec / "llm").rglob("*.json")), "the offline proposer records its exchanges"
    replay = dict(params, llm=dict(params["llm"], mode="replay", replay_dir=str(rec / "llm")))
    out = tmp_path / "replayed"
    stage1.run(replay, out)
    assert _ranking(out) == _ranking(rec)


def test_result_neutral_params_keep_the_folder(params):
    groups = ("stage1", "llm", "seed")
    base = fingerprint(params, groups)
    assert fingerprint(dict(params, llm=dict(params["llm"], mode="replay")), groups) == base
    assert fingerprint(dict(params, stage1=dict(params["stage1"], workers=1)), groups) == base
    assert fingerprint(dict(params, stage1=dict(params["stage1"], generations=3)), groups) != base
