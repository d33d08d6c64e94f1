"""Learned forward models (``torchreps.models``), usable without any policy-search code."""
