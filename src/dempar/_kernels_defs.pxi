# Definitions shared by every part of the kernels (included by _kernels.pyx).

cdef extern from "_omp.h" nogil:
    int omp_get_thread_num()
    int omp_get_num_threads()
    int omp_get_max_threads()
    int dp_openmp_enabled()
    int dp_openmp_version()
    int dp_cpu_has_avx2()
    int dp_built_for_avx2()
    void dp_critical_add3(double *a, double x, double y, double z)
    void dp_critical_pair3(double *a, double *b, double x, double y, double z)
    void dp_atomic_add3(double *a, double x, double y, double z)
    void dp_barrier()
    int dp_fetch_inc(int *p)
    double dp_now()
    void dp_set_error(int *err, int *ea, int *eb, double *ev, int code, int a, int b, double v)

# method codes; the Python layer maps names to these
M_CRITICAL = 0
M_FULL = 1
M_BOUNDARY = 2
M_HYBRID = 3
M_COLOUR = 4
M_ATOMIC = 5
M_PRIVATE = 6
M_UNPROTECTED = 7

cdef enum:
    CRITICAL = 0
    FULL = 1
    BOUNDARY = 2
    HYBRID = 3
    COLOUR = 4
    ATOMIC = 5
    PRIVATE = 6
    UNPROTECTED = 7

# write modes, as recorded in schedules
cdef enum:
    PLAIN = 0
    ATOM = 1
    LOCK = 2

# error codes reported by run()
ERR_NONE = 0
ERR_OVERLAP = 1
ERR_ESCAPED = 2
ERR_NONFINITE = 3
ERR_NOMEM = 4
ERR_LISTSIZE = 5
ERR_FAST = 6
ERR_WALL = 7

cdef enum:
    E_NONE = 0
    E_OVERLAP = 1
    E_ESCAPED = 2
    E_NONFINITE = 3
    E_NOMEM = 4
    E_LISTSIZE = 5
    E_FAST = 6       # a sphere moved more than the smallest diameter in one drift
    E_WALL = 7       # a sphere overlaps a wall by more than half its radius

ctypedef uint32_t entry_t   # (j << 5) | image-shift code (0..26)

cdef struct Frictionless:
    char unused
cdef struct Frictional:
    char unused
ctypedef fused model_t:
    Frictionless
    Frictional



# ---------------------------------------------------------------- fork

# libgomp's thread pool does not survive fork(): a child whose parent ran a team of
# more than one thread hangs in its first such team.  The child learns it here (the
# hook below), and its teams get one thread, as if the runtime granted no more
# (which every kernel allows); resolve_threads asks for one there and says why.
# TEAM_STARTED is set by Engine._enter for any call on more than one thread.
cdef bint TEAM_STARTED = False
cdef bint FORKED_AFTER_TEAM = False


cdef inline int team_size(int T) noexcept nogil:
    """The threads to ask for a team of T: 1 in a child forked after a team (set
    before any thread of the child runs, so only read here)."""
    return 1 if T > 1 and FORKED_AFTER_TEAM else T


def _after_fork_in_child():
    global FORKED_AFTER_TEAM
    if TEAM_STARTED:
        FORKED_AFTER_TEAM = True


os.register_at_fork(after_in_child=_after_fork_in_child)


def forked_after_team() -> bool:
    """Whether this process was forked from one that had run a team of threads."""
    return bool(FORKED_AFTER_TEAM)
