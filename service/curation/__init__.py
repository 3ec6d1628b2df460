"""Curation: curators' reviews (verdicts with an audit trail) that override automatic flags."""
