"""Campaigns: many robot stations over a span, which SLDs each blasts, and the total."""
