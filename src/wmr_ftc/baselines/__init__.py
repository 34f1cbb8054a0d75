"""Conventional (non-PPC) control laws from the WMR literature, written as user laws
(:mod:`wmr_ftc.user_laws`) to compare with the paper's: name one in a scenario as
``law = "wmr_ftc.baselines.kanayama:kanayama"``."""
