"""Studies over many runs, each owning its data, tables and figures: :mod:`.reproduce` (the
paper's Section 5 and its claims), :mod:`.compare` (one scenario, several laws), :mod:`.admissible`
(the random admissible space of Theorem 1), :mod:`.theorem` (Theorem 1 checked on it),
:mod:`.breakdown` (faults beyond the assumptions), :mod:`.rate` (sampled-data control rate),
:mod:`.tune` (envelope and gain design for a sampled-data deployment).

The modules are imported by name (``from wmr_ftc.studies import theorem``); this package
re-exports nothing.
"""
