"""Control laws from the WMR and fault-tolerant-control literature, written as user laws
(:mod:`wmr_ftc.user_laws`) to compare with the paper's; name one in a scenario by its
import path, ``law = "wmr_ftc.baselines.<module>:<function>"``:

``kanayama:kanayama``                 Kanayama et al. (ICRA 1990) kinematic tracking and a
                                      proportional wheel-speed loop
``funnel:funnel``                     funnel control (Ilchmann, Ryan & Sangwin 2002; the
                                      relative-degree-two cascade) of a look-ahead point, on
                                      the scenario's own envelope k(t)
``sliding_mode:sliding_mode``         Kanayama's commands tracked by a boundary-layer
                                      sliding-mode wheel-speed loop (passive FTC)
``ppc_feedforward:ppc_feedforward``   the paper's PPC with a velocity feed-forward in alpha1
                                      (our variant, not the paper's)
``adaptive_ftc:adaptive_ftc``         active FTC: Kanayama's commands, a speed loop scaled by
                                      projection-bounded adaptive estimates of the inverse
                                      actuator effectiveness (a law with a state)

Each module's notes give its references, equations, gains and why; ``docs/baselines.md``
compares them.
"""
