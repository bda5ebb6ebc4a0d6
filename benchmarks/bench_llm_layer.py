"""Speed of the LLM layer, each row against a reference measured in the same run.

    .venv/bin/python benchmarks/bench_llm_layer.py [--reps 200]

Rows:
  * offline proposer, one operation (mutation / crossover / refine / restart, recorded to a
    store) vs. the reference: the sandbox smoke test of one candidate (what the search pays per
    candidate anyway);
  * record store: RecordedBackend.complete in replay mode vs. the reference: reading and
    json-decoding the same file directly;
  * OpenAI backend round trip to the local fake server vs. the reference: a bare httpx POST of
    the same body to the same server (the SDK + retry wrapper overhead).
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path


def _time(fn, reps: int) -> float:
    """Median seconds per call over ``reps`` calls (after one warm-up)."""
    fn()
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=100)
    args = ap.parse_args()
    reps = args.reps

    from evonav.llm import CandidateView, Feedback, OpContext
    from evonav.llm.backend import BackendConfig, OpenAIBackend
    from evonav.llm.chat import ChatRequest
    from evonav.llm.fake_server import FakeChatServer
    from evonav.llm.offline import OfflineProposer
    from evonav.llm.record import ExchangeStore, RecordedBackend
    from evonav.rewards.builtin import SEED_REWARD_SOURCE
    from evonav.rewards.sandbox import SandboxPool

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        prop = OfflineProposer(seed=0, store=ExchangeStore(tmp / "off", "record"))
        pop = prop.initial_population(SEED_REWARD_SOURCE, 8, context=OpContext())
        views = [CandidateView(id=f"c{i}", source=p.source, score=0.1 * i)
                 for i, p in enumerate(pop)]
        k = iter(range(10**9))
        ops = {
            "mutation": lambda: prop.mutate(views[3], "", context=OpContext(seed=next(k))),
            "crossover": lambda: prop.crossover(views[2], views[5], "",
                                                context=OpContext(seed=next(k))),
            "refine (metrics)": lambda: prop.refine(
                views[4], Feedback(metrics={"SR": 0.7, "CR": 0.2, "TR": 0.1}),
                context=OpContext(seed=next(k))),
            "restart": lambda: prop.random_restart(context=OpContext(seed=next(k))),
        }
        with SandboxPool(workers=1) as pool:
            ref_smoke = _time(lambda: pool.smoke_test(pop[1].source), max(5, reps // 10))
        for name, fn in ops.items():
            rows.append((f"offline {name}", _time(fn, reps), "sandbox smoke test", ref_smoke))

        # record store replay vs direct file read
        class Echo:
            name, model = "openai", "m"

            def complete(self, request, n=1):
                from evonav.llm.chat import CallStats, Completion
                return [Completion(text="x" * 4000, sample_index=i) for i in range(n)], \
                    CallStats()
        req = ChatRequest.of([("system", "s" * 3000), ("user", "u" * 6000)], "m",
                             temperature=1.0, seed=0)
        RecordedBackend(ExchangeStore(tmp / "rec", "record"), Echo()).complete(req, 1)
        rep_store = ExchangeStore(tmp / "rec", "replay")
        rep = RecordedBackend(rep_store, None, name="openai", model="m")
        rep_store.next_occurrence = lambda d: 0  # always occurrence 0 for the benchmark
        entry = next((tmp / "rec" / "exchanges").glob("*.json"))
        rows.append(("record store replay (9 kB prompt)", _time(lambda: rep.complete(req, 1), reps),
                     "json.loads(file)", _time(lambda: json.loads(entry.read_text()), reps)))

        # backend round trip vs bare httpx
        import httpx

        with FakeChatServer(responder=lambda r: "ok") as srv:
            be = OpenAIBackend(BackendConfig(base_url=srv.base_url, model="m", timeout_s=10))
            small = ChatRequest.of([("user", "hi")], "m", temperature=0.0)
            body = {"model": "m", "messages": [{"role": "user", "content": "hi"}],
                    "temperature": 0.0}
            client = httpx.Client(timeout=10)
            rows.append(("OpenAIBackend.complete (local server)",
                         _time(lambda: be.complete(small, 1), reps),
                         "bare httpx POST",
                         _time(lambda: client.post(srv.base_url + "/chat/completions",
                                                   json=body).json(), reps)))
            client.close()

    print(f"{'operation':40s} {'median ms':>10s}   {'reference':26s} {'median ms':>10s} "
          f"{'ratio':>7s}")
    for name, t, ref_name, ref in rows:
        print(f"{name:40s} {t * 1e3:10.3f}   {ref_name:26s} {ref * 1e3:10.3f} {t / ref:7.3f}")


if __name__ == "__main__":
    main()
