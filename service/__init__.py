"""Winnow: streaming data curation for robot learning."""

__version__ = "0.1.0"
