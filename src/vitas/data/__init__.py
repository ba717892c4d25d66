"""Data sets: the synthetic paired visuo-tactile data set (tests, demo)."""
