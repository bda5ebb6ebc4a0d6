"""Offline rows read as comparisons of search procedures, not LLMs (issue 26, item 1b)."""

from __future__ import annotations

import json

from evonav.report.proposer_reading import (is_offline, proposer_reading, search_proposers,
                                            table_note)


def test_reading_of_proposer_labels():
    assert is_offline("offline-expert") and is_offline("offline:evonav-offline-rd-3")
    assert not is_offline("llm:gpt-oss-120b") and not is_offline(None)
    assert "compares search procedures, not LLMs" in proposer_reading("offline-neutral")
    assert proposer_reading("llm:gpt-oss-120b") == "LLM gpt-oss-120b"
    assert proposer_reading(None) == "unknown"


def test_table_note_from_the_search_stages(tmp_path):
    def put(stage, setting, name):
        p = tmp_path / "out" / stage / setting / "metrics.json"
        p.parent.mkdir(parents=True)
        p.write_text(json.dumps({"proposer": name}))

    assert table_note(search_proposers(tmp_path)) == ""
    put("stage3", "random", "offline-expert")
    put("eureka", "random", "offline:evonav-offline-rd-3")
    put("card", "no_random", "offline:evonav-offline-rd-3")
    found = search_proposers(tmp_path)
    assert found == {"EvoNav": ["offline-expert"], "Eureka": ["offline:evonav-offline-rd-3"],
                     "CARD": ["offline:evonav-offline-rd-3"]}
    note = table_note(found)
    assert "EvoNav, Eureka, CARD" in note and "compare search procedures" in note
    assert "not LLMs" in note and "mixed" not in note
    # only LLM searches: no note; a method with both kinds is named as mixed
    assert table_note({"EvoNav": ["llm:m"], "Eureka": ["llm:m"]}) == ""
    mixed = table_note({"EvoNav": ["llm:m", "offline-expert"], "Eureka": ["llm:m"]})
    assert "EvoNav mixed offline and LLM" in mixed
