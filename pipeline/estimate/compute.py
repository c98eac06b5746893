"""How many threads the estimate stages' array work runs on.

numpy releases the GIL in its array loops, so large array work splits over
threads.  Every stage that does so (the alignment's plot blocks and sort, the
group geometry, the solve's model parts and normal equations, the clock fit's
fragments) uses this one figure: the cores of the machines radalign is sized
and measured on.
"""
COMPUTE_THREADS = 2
