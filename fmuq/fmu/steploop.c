/* The fixed-step co-simulation loop of fmuq.fmu.drivers_cs (FMI 2, no inputs, one output type) in C:
   for each precomputed step, fmi2DoStep(c, now[k], h[k], fmi2True) then fmi2GetReal (or GetInteger /
   GetBoolean: the same signature) into row k. The same calls with the same doubles as the Python loop
   (so the same bits as FMPy's simulateCS); what it saves is ctypes' conversion of eight arguments and a
   Python loop iteration per step. Compiled and loaded by steploop.py; the Python loop stays the fallback. */
#include <stddef.h>
#include <time.h>

typedef int (*do_step_t)(void *component, double now, double step, int no_set_fmu_state_prior);
typedef int (*getter_t)(void *component, const unsigned int *vr, size_t n, void *values);

/* Returns the number of steps done and sampled. *status: 0 when every step ran, else the status of the
   call that stopped the loop (*which: 0 doStep, 1 the getter), -1 when the monotonic clock passed
   `deadline` before a step (the soft timeout; <= 0: none), -2 when it passed `pause` before a step other
   than the first (the caller goes on from there; <= 0: none). */
long fmuq_cs_steps(void *do_step, void *getter, void *component, const double *now, const double *step,
                   long steps, const unsigned int *vr, size_t n, char *rows, size_t row_bytes,
                   double deadline, double pause, int *status, int *which)
{
    do_step_t step_fn = (do_step_t)do_step;
    getter_t get_fn = (getter_t)getter;
    struct timespec clock;
    for (long k = 0; k < steps; k++) {
        if (deadline > 0.0 || pause > 0.0) {
            clock_gettime(CLOCK_MONOTONIC, &clock);
            double seconds = (double)clock.tv_sec + 1e-9 * (double)clock.tv_nsec;
            if (deadline > 0.0 && seconds > deadline) {
                *status = -1;
                return k;
            }
            if (k > 0 && pause > 0.0 && seconds > pause) {
                *status = -2;
                return k;
            }
        }
        int s = step_fn(component, now[k], step[k], 1);
        if (s > 1) {  /* above fmi2Warning */
            *status = s;
            *which = 0;
            return k;
        }
        s = get_fn(component, vr, n, rows + (size_t)k * row_bytes);
        if (s > 1) {
            *status = s;
            *which = 1;
            return k;
        }
    }
    *status = 0;
    return steps;
}
