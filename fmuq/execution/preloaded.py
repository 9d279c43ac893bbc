"""Imported last by the workers' fork server (fmuq.execution.prestart): everything the server imported before
it is moved out of the cyclic garbage collector's reach (gc.freeze), in the server and so in every process it
forks. Why: a forked worker's first full collection otherwise traverses every object of the preload (about
0.1 s of CPU per worker with the report's matplotlib and xarray, before its first line of work) and writes
to their pages, which the kernel then copies. The objects are module-level and live as long as the process
anyway; this is the pattern the gc module's documentation gives for a process that forks without exec."""

import gc

gc.freeze()
