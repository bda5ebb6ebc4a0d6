"""Seed manifests: distinct, disjoint, deterministic, stored and re-checked."""

from __future__ import annotations

import json

import numpy as np
import pytest

from evonav.sim import manifest as mf


def test_standard_manifests_are_distinct_disjoint_and_deterministic():
    test = mf.make_manifest("test", 500)
    val = mf.make_manifest("val", 100)
    st2 = mf.make_manifest("stage2", 50)
    assert len(test) == 500 and len(set(test)) == 500
    assert test.seeds[:3] == (100_000, 100_001, 100_002)
    assert mf.make_manifest("test", 500) == test
    mf.check_disjoint(test, val, st2, [mf.train_seed(i) for i in range(1000)])
    assert all(mf.is_eval_seed(s) for s in test)
    assert not mf.is_eval_seed(mf.train_seed(0))
    # a later chunk continues the block without overlap
    more = mf.make_manifest("test", 10, start=500)
    mf.check_disjoint(test, more)


def test_crowdnav_seed_sequence():
    s = mf.crowdnav_seeds(500)
    assert s[:3] == [1425, 1427, 1429]
    assert s[249] == 1923 and s[250] == 1425  # wraps at the test size 500
    assert len(set(s)) == 250
    assert mf.crowdnav_reset_seeds(2) == [1426, 1428]
    m = mf.crowdnav_manifest(500)
    assert m.allow_duplicates and "250 distinct" in m.note
    with pytest.raises(ValueError, match="not distinct"):
        mf.SeedManifest(purpose="custom", seeds=tuple(s))


def test_save_load_and_verify(tmp_path):
    m = mf.make_manifest("val", 20)
    p = m.save(tmp_path / "val.json")
    assert mf.SeedManifest.load(p) == m
    d = json.loads(p.read_text())
    d["seeds"][3] = 7
    p.write_text(json.dumps(d))
    with pytest.raises(ValueError, match="differ"):
        mf.SeedManifest.load(p)
    assert mf.SeedManifest.load(p, verify=False).seeds[3] == 7
    (tmp_path / "bad.json").write_text("[1, 2]")
    with pytest.raises(ValueError, match="not a seed manifest"):
        mf.SeedManifest.load(tmp_path / "bad.json")


def test_bad_arguments():
    with pytest.raises(ValueError, match="unknown purpose"):
        mf.make_manifest("tset", 5)
    with pytest.raises(ValueError):
        mf.make_manifest("test", 0)
    with pytest.raises(ValueError):
        mf.make_manifest("test", 10, start=mf.BLOCK_SIZE - 5)
    with pytest.raises(ValueError, match="outside"):
        mf.SeedManifest(purpose="custom", seeds=(-1,))
    with pytest.raises(TypeError):
        mf.SeedManifest(purpose="custom", seeds=(1.5,))
    assert mf.SeedManifest(purpose="custom", seeds=(np.int64(3),)).seeds == (3,)
    with pytest.raises(ValueError, match="appears in"):
        mf.check_disjoint([1, 2], [2, 3])
