"""Mixing: dataset weights, exact counts and reproducible sampling into training manifests."""
