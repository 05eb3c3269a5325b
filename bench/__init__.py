"""The benchmarks: ``python -m bench`` lists them (see ``bench/harness.py``)."""
