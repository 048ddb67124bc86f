"""Test harnesses that exercise every layer at once from outside: the MAVLink fuzzer
(``python -m harness.fuzz``) and the PX4-style shim (``harness.shim``)."""
