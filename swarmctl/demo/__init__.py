"""The whole system on one machine: a local fleet harness (router, mock vehicles, agents)
and the demo that flies it. For the demo, tests and benchmarks; no flying code imports it."""
