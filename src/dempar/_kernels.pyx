# cython: language_level=3
"""Compiled core of dempar: neighbour search, contact forces, integration.

How each force-accumulation method avoids write races
=====================================================

The force loop visits pairs ``(i, j)`` and writes ``F[i] += f`` and, with
action-reaction, ``F[j] -= f``.  Particles are kept in cell-sorted order and the
half list stores each pair once, under its lower index ``i < j``.  Work is cut
into *chunks*: contiguous particle ranges for the row methods, contiguous runs of
same-colour blocks for multicolour.  Chunks are computed here, balanced by list
entries (a touching one weighing 3), and handed to threads round-robin (chunk ``c`` to thread ``c mod
nthreads``); every argument below is about chunks, so it holds whatever number of
threads the OpenMP runtime really grants.  ``schedule()`` replays the very same
chunk functions with a recording sink instead of force arrays, so the race checker
in ``dempar.schedule`` sees the schedule the kernels execute.

* ``critical``: every update of a pair runs inside the one unnamed OpenMP critical
  section, so all writes to any particle are mutually exclusive.
* ``full-list``: a full list (each pair under both particles); a row writes only
  its own particle, and each particle has exactly one row, so no location has two
  writers.  Each particle's sum runs in list order, independent of the thread count.
* ``critical-boundary``: a particle is flagged when writes to it come from more than
  one chunk.  Any pair touching a flagged particle does all its writes inside the
  critical section; a flagged row owner never writes outside it.  Unflagged
  particles are written by a single chunk only.  (Locking only "foreign" partners,
  as a literal reading of the study suggests, races: see docs/methods.md.)
* ``hybrid``: a pair inside one chunk uses action-reaction; a pair across chunks is
  evaluated from both sides (the half list plus a transposed list of cross pairs),
  each side writing only its own row particle.  Every particle is written by the
  chunk that owns it only.
* ``multicolour``: block ``C`` (a cell, as lower corner) handles the cell pairs whose
  component-wise minimum is ``C``; it writes only cells ``C + {0,1}^3``.  The half
  list of each particle is grouped by the block offset ``o`` so a block reads its
  pairs as contiguous segments.  Blocks of one colour (cell coordinates of equal
  parity, or mod 3 on a 3-cell periodic axis) have disjoint write sets; colours are
  separated by barriers.  Each particle's sum has a fixed order whatever the thread
  count.  A colour's chunk is cut into pieces of whole blocks that threads take
  from a shared counter, their own chunk's first; since any thread may run any
  piece, ``schedule()`` records pieces as the chunks of multicolour.
* ``atomic``: both updates of every pair are ``omp atomic``.
* ``private``: a chunk writes its own rows directly (in the half list no other chunk
  writes them: partners lie above their row) and its partners beyond its rows, up
  to its last partner, into its own buffer; after a barrier a second loop adds the
  buffers per particle in chunk order.
* ``unprotected`` (hidden, tests only): action-reaction with plain writes.  It races
  across chunk boundaries and exists to prove that the race tests can fail.

Friction is a compile-time switch (fused tag types): a frictionless system has no
angular arrays and its pair loop contains no tangential terms.  The Hertz law is
a constant of the pair walk (a copy of its slab loop per law, as per uniform
radii): it multiplies the same spring and dashpots by one factor, and a Hooke
pair pays nothing for it (a wall contact, one predicted branch).
"""

cimport cython
from cython.parallel cimport parallel, prange
from libc.math cimport sqrt, fabs, floor, fmin, fmax, isinf, INFINITY
from libc.stdlib cimport malloc, calloc, realloc, free
from libc.string cimport memcpy, memset
from libc.stdint cimport int64_t, uint32_t
import os

import numpy as np
cimport numpy as cnp

cnp.import_array()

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


cdef struct EntryBuf:
    entry_t *p
    Py_ssize_t len, cap
    # a cell's candidate partners during the list build (scan_cells): 8 columns of
    # ccap doubles, 2 of entries, one of block offsets
    double *cd
    entry_t *ci
    unsigned char *co
    Py_ssize_t ccap
    # this chunk's scan ran out of memory: its own flag, because the shared st.err
    # is written meanwhile by other threads' overlap reports (a plain write or read
    # of it there was a data race that ThreadSanitizer found, .ci/tsan)
    int nomem
    # to 128 bytes: each thread writes its own buffer's len at every entry, and with
    # 56-byte buffers two threads' fields shared a cache line wherever malloc put the
    # array (rebuilds at 2 threads on large took 8.5 or 9.7 ms by that placement)
    char pad[68]


# the largest team: _enter's thread limit, and tbusy's 8 slots per thread
cdef enum:
    MAX_TEAM = 1024


cdef struct State:
    int n
    int friction
    # per-particle arrays, cell-sorted order, (n, 3) row-major where 3-wide
    double *x
    double *v
    double *f
    double *om
    double *tq
    double *x0
    double *rad
    double *mass
    # the mass the kicks divide by: mass itself, or with fixed spheres a copy holding
    # inf for those (dt / inf = 0: they keep their velocity, zero, and position)
    double *kmass
    int has_fixed
    int64_t *ids
    # box crossings per periodic axis (x + img L is the unwrapped position); NULL
    # without a periodic axis, where nothing wraps
    int *img
    # contact law and integration
    double kn, gn, xmu, gt, dt
    int hertz            # Hertz: the law's forces times sqrt(overlap R_eff) (gran/hertz)
    int uniform_mass     # all masses equal: m_eff of every pair is meff0 (no division)
    int uniform_inertia  # all masses and radii equal: one rotational kick factor
    double meff0
    double grav[3]
    # box: per axis periodic, or walls on either side (has_lo/has_hi)
    int periodic[3]
    int has_lo[3]
    int has_hi[3]
    double lo[3]
    double hi[3]
    double L[3]
    int nwall            # walled axes, in x, y, z order (LAMMPS applies one fix per axis)
    int wall_axis[3]
    int moved[1024]      # per-thread displacement flags (threads <= 1024)
    # the per-particle phases' split (balance_step): thread t integrates ib[t]..ib[t+1]
    int ib[1025]
    int ib_n             # team size ib is for (0: none yet, an equal split is used)
    int ib_steps         # steps timed since the last rebalance
    double itime[8 * MAX_TEAM]   # itime[8 t]: thread t's seconds in those phases (a cache line each)
    # thread t's busy seconds since reset_timings, barrier waits left out: tbusy[8 t]
    # in the force phase, tbusy[8 t + 1] in the per-particle phases (a line each)
    double tbusy[8 * MAX_TEAM]
    double skin
    double dmin          # smallest diameter (inf for no particles)
    double edge          # minimum cell edge: largest contact distance + skin
    double max_cells     # cap on cell count for open axes
    # cell grid
    int nc[3]
    # cell (q0, q1, q2) has index q0 cs[0] + q1 cs[1] + q2 cs[2]; the axis with the
    # largest stride, outer, cuts the rows into the layers that chunks are made of
    int cs[3]
    int outer
    int forced_outer     # -1: the axis with the most cells; else that axis (experiments)
    int ncell
    int ccap
    double clo[3]
    double cw[3]
    int *cell_start      # ncell + 1
    int *cell_next       # ncell (scratch)
    int *hist            # nth * ncell: each thread's count, then next slot, per cell (the sort)
    Py_ssize_t hist_cap
    Py_ssize_t *tsum     # 2 (T + 1): per-thread or per-chunk sums of a rebuild's prefix sums
    int *cell_of         # n
    int *perm            # n
    double *tmp          # 3n scratch for permutation
    double *ext          # 6 (T + 1) per-thread extents during a rebuild
    int64_t *tmpi        # n scratch
    double shift[81]
    # half list: seg[8 i + o] .. seg[8 i + o + 1] are i's pairs of block offset o
    int *seg
    entry_t *hent
    int *hrow            # row particle of each half-list entry (chunks are flat entry ranges)
    int *touch           # n + 1: touching half-list entries of rows 0..i at the last build
    int *ftouch          # n + 1: the same for the full list
    Py_ssize_t hcap
    # full list (built on demand)
    int *foff
    entry_t *fent
    int *frow
    Py_ssize_t fcap
    int full_version
    EntryBuf *bufs       # per-chunk scratch of the list build
    int *lchunk          # nbuf + 1 cell chunks of the list build
    int nbuf
    int halt             # team decision, written by thread 0 between barriers
    int steps_done
    int list_version
    int nbuild
    # thread plan (per chunk count T)
    int pT
    int plan_version[8]
    int *pc              # T + 1 half-list particle chunks
    int *fc              # T + 1 full-list particle chunks
    unsigned char *flag  # n
    int *roff            # n + 1, hybrid reverse cross-chunk entries
    entry_t *rent
    int *rrow
    Py_ssize_t rcap
    int *band            # 4 T: chunk t buffers rows band[4t]..band[4t+1] and band[4t+2]..band[4t+3]
    double *pbuf         # T * 3n
    double *ptq          # T * 3n (friction)
    Py_ssize_t pcap
    int ncol
    int *blk             # ncell block cells sorted by colour
    int *coff            # ncol + 1
    int *cchunk          # ncol * (PIECES T + 1), the pieces' bounds in the colour sweep
    int *ctake           # ncol * T * 16: next piece of chunk t in colour k (a cache line each)
    int *mrow            # colour sweep: half-list entries block by block in colour order,
    entry_t *ment        # mrow their row particle
    Py_ssize_t mcap
    int bcap
    # errors (first one wins)
    int err
    int err_a
    int err_b
    double err_val
    # timings (s)
    double t_integrate, t_neigh, t_force
    int threads_used
    int *bstart          # ncell + 1: where each sorted block's entries start in the sweep
    Py_ssize_t *bw       # ncell + 1: the blocks' weights (touching entries 3), prefix summed
    int pfill            # forces_team: plan_start's result (1, 2: the team finishes the plan)
    int stale            # the lists are unusable (an allocation failed): rebuild before forces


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


# ---------------------------------------------------------------- helpers

# tests only (fail_allocations): growths allowed (-1: all) and growths counted since
cdef int ALLOC_BUDGET = -1
cdef int ALLOC_USED = 0
cdef bint ALLOC_ONLY = False


cdef inline void* try_realloc(void* p, Py_ssize_t nbytes) noexcept nogil:
    """realloc, or NULL for the growths that fail_allocations picks (tests)."""
    # threads of a list build grow their buffers at once: count atomically
    cdef int k
    if ALLOC_BUDGET >= 0:
        k = dp_fetch_inc(&ALLOC_USED)
        if k == ALLOC_BUDGET or (k > ALLOC_BUDGET and not ALLOC_ONLY):
            return NULL
    return realloc(p, nbytes if nbytes > 0 else 8)


cdef inline void* grow(void* p, Py_ssize_t nbytes, int* err) noexcept nogil:
    """realloc that records an out-of-memory error instead of losing the pointer.

    The caller may already have raised the array's capacity: forget_capacities
    sets every capacity back before the state is used again.
    """
    cdef void* q = try_realloc(p, nbytes)
    if q == NULL:
        err[0] = E_NOMEM
        return p
    return q


cdef inline void set_err(State* st, int code, int a, int b, double val) noexcept nogil:
    """Report an error found at internal row a (and row b for an overlap).

    The rows are named by caller id at once: a rebuild later in the same step
    reorders them (an escape found by the drift named the wrong particle).  Of the
    errors of one step the smallest (code, a, b) is kept, so the report does not
    depend on which thread found its error first.
    """
    cdef int ia = <int>st.ids[a] if 0 <= a < st.n else a
    cdef int ib = (<int>st.ids[b] if 0 <= b < st.n else b) if code == E_OVERLAP else b
    # several threads may detect errors at once: dp_set_error keeps one report whole
    dp_set_error(&st.err, &st.err_a, &st.err_b, &st.err_val, code, ia, ib, val)


cdef void balanced_chunks(const int* off, int stride, const int* extra, double wextra, int n,
                          int T, int* out) noexcept nogil:
    """Cut rows 0..n into T contiguous chunks of near-equal cost.

    Rows 0..i cost their list entries (off[stride*i] - off[0]) plus wextra times
    extra[i], a prefix count (NULL: one per row).
    """
    cdef int t = 1, i
    cdef double total = <double>(off[stride * n] - off[0]) + wextra * (extra[n] if extra != NULL else n)
    out[0] = 0
    for i in range(n):
        while t < T and ((off[stride * (i + 1)] - off[0])
                         + wextra * (extra[i + 1] if extra != NULL else i + 1)) >= total * t / T:
            out[t] = i + 1
            t += 1
    while t <= T:
        out[t] = n
        t += 1
    out[T] = n


# ---------------------------------------------------------------- pair law

cdef struct Pair:
    double fx, fy, fz      # force on i (j gets the opposite)
    double tx, ty, tz      # torque factor: torque_i -= r_i * t, torque_j -= r_j * t


cdef struct Ctx:
    # what the pair law reads, copied into a local per chunk: the compiler can
    # then keep it in registers, since force stores cannot alias a local
    const double *x
    const double *v
    const double *om
    const double *rad
    const double *mass
    const double *kmass
    int has_fixed
    State *owner         # for error reports only
    double kn, gn, xmu, gt
    int hertz
    int uniform_mass
    double meff0
    int uniform          # all masses and radii equal (State.uniform_inertia)
    double r0, rs0, deep2  # their radius, contact distance, squared deepest resolvable distance
    double shift[81]


cdef inline void make_ctx(const State* st, Ctx* c) noexcept nogil:
    c.x = st.x; c.v = st.v; c.om = st.om; c.rad = st.rad; c.mass = st.mass
    c.kmass = st.kmass; c.has_fixed = st.has_fixed
    c.owner = <State*>st
    c.kn = st.kn; c.gn = st.gn; c.xmu = st.xmu; c.gt = st.gt; c.hertz = st.hertz
    c.uniform_mass = st.uniform_mass; c.meff0 = st.meff0
    c.uniform = st.uniform_inertia
    c.r0 = st.rad[0] if st.n > 0 else 0.0
    c.rs0 = c.r0 + c.r0
    c.deep2 = (c.rs0 - 0.5 * c.r0) * (c.rs0 - 0.5 * c.r0)
    memcpy(c.shift, st.shift, sizeof(c.shift))


cdef inline void hooke(model_t* tag, const Ctx* c, double delx, double dely, double delz,
                       double rsq, double r, double radsum, double meff, double reff,
                       double vr1, double vr2, double vr3,
                       double sw1, double sw2, double sw3, bint hertz, Pair* p) noexcept nogil:
    """The contact law, LAMMPS gran/hooke (or gran/hertz), for a touching pair or a
    wall contact.

    del: centre-to-centre vector (wall to centre for a wall), r = |del|, radsum the
    contact distance, reff the effective radius r_i r_j / (r_i + r_j) (the radius
    for a wall; read with Hertz only), vr the relative velocity, sw = r_i w_i + r_j
    w_j (friction only), hertz the law (c.hertz; the pair walk passes it as a
    constant).  Writes the force on the first body and the torque factor into p.
    """
    cdef double rinv, rsqinv, vnnr, damp, ccel
    cdef double vn1, vn2, vn3, vt1, vt2, vt3, wr1, wr2, wr3, vtr1, vtr2, vtr3
    cdef double vrel2, fn, ft, fs1, fs2, fs3, ph = 1.0
    rinv = 1.0 / r
    rsqinv = 1.0 / rsq
    # normal component
    vnnr = vr1*delx + vr2*dely + vr3*delz
    # normal force = Hookean spring + normal velocity damping
    damp = meff * c.gn * vnnr * rsqinv
    ccel = c.kn * (radsum - r) * rinv - damp
    if hertz:
        # LAMMPS gran/hertz: spring, dashpot and tangential dashpot times
        # sqrt(overlap R_eff), the Hertzian contact radius
        ph = sqrt((radsum - r) * reff)
        ccel = ccel * ph
    if model_t is Frictionless:
        p.fx = delx * ccel
        p.fy = dely * ccel
        p.fz = delz * ccel
    else:
        vn1 = delx * vnnr * rsqinv
        vn2 = dely * vnnr * rsqinv
        vn3 = delz * vnnr * rsqinv
        # tangential component
        vt1 = vr1 - vn1
        vt2 = vr2 - vn2
        vt3 = vr3 - vn3
        # relative rotational velocity
        wr1 = sw1 * rinv
        wr2 = sw2 * rinv
        wr3 = sw3 * rinv
        # relative velocity at the contact point
        vtr1 = vt1 - (delz*wr2 - dely*wr3)
        vtr2 = vt2 - (delx*wr3 - delz*wr1)
        vtr3 = vt3 - (dely*wr1 - delx*wr2)
        vrel2 = vtr1*vtr1 + vtr2*vtr2 + vtr3*vtr3
        # tangential damping (meff gt |vtr|) capped by Coulomb friction (fn).  LAMMPS
        # writes min(fn, fs) / |vtr|; a sticking contact needs neither the square root
        # nor the division (same force to round-off), a sliding one has |vtr| > 0.
        fn = c.xmu * fabs(ccel * r)
        ft = meff * c.gt
        if hertz:
            ft = ft * ph
        if ft * ft * vrel2 > fn * fn:
            ft = fn / sqrt(vrel2)
        fs1 = -ft * vtr1
        fs2 = -ft * vtr2
        fs3 = -ft * vtr3
        p.fx = delx * ccel + fs1
        p.fy = dely * ccel + fs2
        p.fz = delz * ccel + fs3
        p.tx = rinv * (dely*fs3 - delz*fs2)
        p.ty = rinv * (delz*fs1 - delx*fs3)
        p.tz = rinv * (delx*fs2 - dely*fs1)


# ---------------------------------------------------------------- sinks

cdef struct Direct:
    # particles lo..hi go to the shared force (torque) arrays F, TQ; the others to
    # the chunk's private buffers BF, BTQ (private only; elsewhere lo..hi is all)
    double *F
    double *TQ
    double *BF
    double *BTQ
    int lo, hi


cdef struct Recorder:
    int64_t *loc
    int *chunk
    int *phase
    unsigned char *mode
    Py_ssize_t len, cap
    int cur_chunk, cur_phase, buf, n
    int lo, hi           # as Direct: particles lo..hi are recorded as shared writes
    int err
    bint store           # keep the writes (schedule) or only count the work (work_counts)
    # the work walked since replay's last tally: entries, touching ones, touching
    # ones whose writes take the lock
    Py_ssize_t entries, touching, locked

ctypedef fused sink_t:
    Direct
    Recorder


cdef inline void record(Recorder* s, int k, int mode) noexcept nogil:
    if not s.store:
        return
    if s.len == s.cap:
        s.cap = 2 * s.cap + 1024
        s.loc = <int64_t*>grow(s.loc, s.cap * sizeof(int64_t), &s.err)
        s.chunk = <int*>grow(s.chunk, s.cap * sizeof(int), &s.err)
        s.phase = <int*>grow(s.phase, s.cap * sizeof(int), &s.err)
        s.mode = <unsigned char*>grow(s.mode, s.cap, &s.err)
        if s.err:
            s.len = 0
            return
    s.loc[s.len] = <int64_t>(0 if s.lo <= k < s.hi else s.buf) * s.n + k
    s.chunk[s.len] = s.cur_chunk
    s.phase[s.len] = s.cur_phase
    s.mode[s.len] = mode
    s.len += 1


cdef inline void put(model_t* tag, sink_t* s, int k, double sgn, const Pair* p,
                     double rad, int mode, bint check) noexcept nogil:
    """F[k] += sgn * f and torque[k] -= rad * t, with the given protection.

    check: k may lie outside the sink's shared range lo..hi (private's partners).
    """
    cdef double* F
    cdef double* TQ
    cdef bint shared = not check or <unsigned>(k - s.lo) < <unsigned>(s.hi - s.lo)
    if sink_t is Recorder:
        record(s, k, mode)
    else:
        F = (s.F if shared else s.BF) + 3 * <Py_ssize_t>k
        if mode == PLAIN:
            F[0] += sgn * p.fx
            F[1] += sgn * p.fy
            F[2] += sgn * p.fz
        elif mode == ATOM:
            dp_atomic_add3(F, sgn * p.fx, sgn * p.fy, sgn * p.fz)
        else:
            dp_critical_add3(F, sgn * p.fx, sgn * p.fy, sgn * p.fz)
        if model_t is Frictional:
            TQ = (s.TQ if shared else s.BTQ) + 3 * <Py_ssize_t>k
            if mode == PLAIN:
                TQ[0] -= rad * p.tx
                TQ[1] -= rad * p.ty
                TQ[2] -= rad * p.tz
            elif mode == ATOM:
                dp_atomic_add3(TQ, -rad * p.tx, -rad * p.ty, -rad * p.tz)
            else:
                dp_critical_add3(TQ, -rad * p.tx, -rad * p.ty, -rad * p.tz)


cdef inline void put_pair_locked(model_t* tag, sink_t* s, int i, int j, const Pair* p,
                                 double ri, double rj) noexcept nogil:
    """Both updates of one pair inside one critical section."""
    if sink_t is Recorder:
        record(s, i, LOCK)
        record(s, j, LOCK)
    else:
        dp_critical_pair3(&s.F[3*i], &s.F[3*j], p.fx, p.fy, p.fz)
        if model_t is Frictional:
            dp_critical_add3(&s.TQ[3*i], -ri * p.tx, -ri * p.ty, -ri * p.tz)
            dp_critical_add3(&s.TQ[3*j], -rj * p.tx, -rj * p.ty, -rj * p.tz)


# ---------------------------------------------------------------- chunk loops
#
# A chunk is a flat range of list entries with the row of each entry beside it.
# It is evaluated in slabs of SLAB entries, in two passes: the first computes
# every entry's distance and keeps the touching ones without a branch (about 40%
# of the entries touch, so a branch per entry mispredicts often, and so does the
# end of every short row); the second evaluates the contact law for the kept
# entries and writes the forces under the chunk's write rule.

cdef enum:
    SLAB = 128


# write rules of a chunk
cdef enum:
    W_REACT = 0      # F[i] += f, F[j] -= f, each write under the given mode
    W_LOCKED = 1     # both writes of a pair inside one critical section
    W_BOUNDARY = 2   # locked when i or j is flagged, else plain action-reaction
    W_OWN = 3        # F[i] += f only (full list, hybrid's transposed entries)
    W_SPLIT = 4      # F[i] += f, and F[j] -= f when j < bound (hybrid's half entries)
    W_BUFFERED = 5   # as W_REACT, j outside the sink's shared range into its buffer (private)


cdef struct Slab:
    # slab_fill: the kept entries and their distance vectors
    int n
    int i[SLAB]
    entry_t e[SLAB]
    double dx[SLAB]
    double dy[SLAB]
    double dz[SLAB]
    double rsq[SLAB]
    # slab_gather: what the contact law reads of the two particles
    double rs[SLAB]          # contact distance r_i + r_j (unless uniform)
    double meff[SLAB]        # (unless uniform)
    double rp[SLAB]          # r_i r_j (Hertz, unless uniform)
    double vx[SLAB]          # relative velocity v_i - v_j
    double vy[SLAB]
    double vz[SLAB]
    double wx[SLAB]          # r_i w_i + r_j w_j (friction only)
    double wy[SLAB]
    double wz[SLAB]
    # slab_law: the result of each kept pair
    double fx[SLAB]
    double fy[SLAB]
    double fz[SLAB]
    double tx[SLAB]          # torque factor (friction only)
    double ty[SLAB]
    double tz[SLAB]


cdef inline void slab_fill(sink_t* s, const Ctx* c, const int* row, const entry_t* ent,
                           Py_ssize_t e0, Py_ssize_t e1, Slab* b, bint uniform) noexcept nogil:
    """Keep the entries e0..e1 (at most SLAB) whose spheres touch, with their distance vectors.

    The recorder keeps every entry: race-freedom must hold for any configuration
    the list admits, not only today's contacts.  A NaN distance counts as touching,
    so that a non-finite state reaches the forces and is reported.  `uniform` (a
    constant at each call site, see walk): one contact distance, c.rs0 = r0 + r0,
    the very value the general path computes, and no radius loads.
    """
    cdef Py_ssize_t e, i, j
    cdef int n = 0
    cdef entry_t q
    cdef double dx, dy, dz, rsq, rs
    cdef double rs2 = c.rs0 * c.rs0
    cdef const double* xi
    cdef const double* xj
    cdef const double* sh
    for e in range(e0, e1):
        i = row[e]
        q = ent[e]
        j = q >> 5
        # 64-bit indices and base pointers: the three components become offsets
        xi = c.x + 3 * i
        xj = c.x + 3 * j
        sh = c.shift + 3 * (q & 31)
        dx = xi[0] - xj[0] - sh[0]
        dy = xi[1] - xj[1] - sh[1]
        dz = xi[2] - xj[2] - sh[2]
        rsq = dx*dx + dy*dy + dz*dz
        b.i[n] = <int>i
        b.e[n] = q
        b.dx[n] = dx
        b.dy[n] = dy
        b.dz[n] = dz
        b.rsq[n] = rsq
        if sink_t is Recorder:
            n += 1
        elif uniform:
            n += not (rsq >= rs2)
        else:
            rs = c.rad[i] + c.rad[j]
            n += not (rsq >= rs * rs)
    b.n = n


cdef inline double pair_meff(const Ctx* c, Py_ssize_t i, Py_ssize_t j) noexcept nogil:
    """m_eff of a pair; against a fixed sphere the other's mass (LAMMPS pair gran with
    fix freeze).  Two fixed spheres are at rest, so their m_eff multiplies zero."""
    if c.has_fixed:
        if isinf(c.kmass[i]) and not isinf(c.kmass[j]):
            return c.mass[j]
        if isinf(c.kmass[j]) and not isinf(c.kmass[i]):
            return c.mass[i]
    return c.mass[i] * c.mass[j] / (c.mass[i] + c.mass[j])


cdef inline void slab_gather(model_t* tag, const Ctx* c, Slab* b, int k0, int k1,
                             bint uniform, bint hertz) noexcept nogil:
    """Copy what the contact law reads of kept pairs k0..k1 into the slab's columns.

    The indirect loads stay in this scalar loop, so that slab_law is plain
    arithmetic over columns, which the compiler vectorises.  Uniform systems store
    no contact distance or m_eff (slab_law takes c.rs0, c.meff0).
    """
    cdef int k
    cdef Py_ssize_t i, j
    cdef double ri, rj
    cdef const double* vi
    cdef const double* vj
    cdef const double* wi
    cdef const double* wj
    for k in range(k0, k1):
        i = b.i[k]
        j = b.e[k] >> 5
        if uniform:
            ri = c.r0
            rj = c.r0
        else:
            ri = c.rad[i]
            rj = c.rad[j]
            b.rs[k] = ri + rj
            b.meff[k] = c.meff0 if c.uniform_mass else pair_meff(c, i, j)
            if hertz:
                b.rp[k] = ri * rj
        vi = c.v + 3 * i
        vj = c.v + 3 * j
        b.vx[k] = vi[0] - vj[0]
        b.vy[k] = vi[1] - vj[1]
        b.vz[k] = vi[2] - vj[2]
        if model_t is Frictional:
            wi = c.om + 3 * i
            wj = c.om + 3 * j
            b.wx[k] = ri * wi[0] + rj * wj[0]
            b.wy[k] = ri * wi[1] + rj * wj[1]
            b.wz[k] = ri * wi[2] + rj * wj[2]


cdef inline void slab_law(model_t* tag, const Ctx* c, Slab* b, int k0, int k1,
                          bint uniform, bint hertz) noexcept nogil:
    """The contact law for kept pairs k0..k1, column by column (vectorised; no branch).

    Coincident centres (rsq = 0) give non-finite values here; slab_pair reports
    them and writes no force.
    """
    cdef int k
    cdef double r, rs, meff, reff = 0.0
    cdef Pair p
    for k in range(k0, k1):
        r = sqrt(b.rsq[k])
        rs = c.rs0 if uniform else b.rs[k]
        meff = c.meff0 if uniform else b.meff[k]
        if hertz:
            reff = (c.r0 * c.r0 if uniform else b.rp[k]) / rs
        if model_t is Frictional:
            hooke(tag, c, b.dx[k], b.dy[k], b.dz[k], b.rsq[k], r, rs, meff, reff,
                  b.vx[k], b.vy[k], b.vz[k], b.wx[k], b.wy[k], b.wz[k], hertz, &p)
        else:
            hooke(tag, c, b.dx[k], b.dy[k], b.dz[k], b.rsq[k], r, rs, meff, reff,
                  b.vx[k], b.vy[k], b.vz[k], 0.0, 0.0, 0.0, hertz, &p)
        b.fx[k] = p.fx
        b.fy[k] = p.fy
        b.fz[k] = p.fz
        if model_t is Frictional:
            b.tx[k] = p.tx
            b.ty[k] = p.ty
            b.tz[k] = p.tz


cdef inline void slab_pair(model_t* tag, const Ctx* c, const Slab* b, int k, int i, int j,
                           double ri, double rj, bint uniform, Pair* p) noexcept nogil:
    """Kept pair k's result from the slab, after the overlap check.

    Deeper than half the smaller radius (centres closer than r_i + r_j - min/2, the
    list build's test) the time step cannot resolve the impact: an error.
    Coincident centres (rsq = 0, inside that test too) define no normal: no force.
    """
    cdef double deep
    if uniform:
        deep = c.deep2
    else:
        deep = ri + rj - 0.5 * (ri if ri < rj else rj)
        deep = deep * deep
    if b.rsq[k] < deep:
        set_err(c.owner, E_OVERLAP, i, j, ri + rj - sqrt(b.rsq[k]))
        if b.rsq[k] == 0.0:
            p.fx = 0.0; p.fy = 0.0; p.fz = 0.0; p.tx = 0.0; p.ty = 0.0; p.tz = 0.0
            return
    p.fx = b.fx[k]
    p.fy = b.fy[k]
    p.fz = b.fz[k]
    if model_t is Frictional:
        p.tx = b.tx[k]
        p.ty = b.ty[k]
        p.tz = b.tz[k]


cdef inline void slab_forces(model_t* tag, sink_t* s, const Ctx* c, const State* st,
                             Slab* b, int rule, int mode, int bound, bint uniform,
                             bint hertz) noexcept nogil:
    """Contact law and force writes for the kept entries of a slab, under `rule`."""
    cdef int k, i, j
    cdef double ri, rj
    cdef bint touching = True
    cdef Pair p
    # The frictional law is long enough to pay for its columns; the frictionless
    # one runs faster evaluated entry by entry, inside the write loop.
    if sink_t is Direct and model_t is Frictional:
        slab_gather(tag, c, b, 0, b.n, uniform, hertz)
        slab_law(tag, c, b, 0, b.n, uniform, hertz)
    for k in range(b.n):
        i = b.i[k]
        j = b.e[k] >> 5
        ri = c.r0 if uniform else c.rad[i]
        rj = c.r0 if uniform else c.rad[j]
        if sink_t is Direct:
            if model_t is Frictionless:
                slab_gather(tag, c, b, k, k + 1, uniform, hertz)
                slab_law(tag, c, b, k, k + 1, uniform, hertz)
            slab_pair(tag, c, b, k, i, j, ri, rj, uniform, &p)
        else:
            # the recorder keeps every entry; count the ones the kernel would keep
            touching = not (b.rsq[k] >= (ri + rj) * (ri + rj))
            s.touching += touching
        if rule == W_LOCKED or (rule == W_BOUNDARY and (st.flag[i] or st.flag[j])):
            if sink_t is Recorder:
                s.locked += touching
            put_pair_locked(tag, s, i, j, &p, ri, rj)
        else:
            put(tag, s, i, 1.0, &p, ri, mode, False)
            if rule == W_REACT or rule == W_BOUNDARY or (rule == W_SPLIT and j < bound):
                put(tag, s, j, -1.0, &p, rj, mode, False)
            elif rule == W_BUFFERED:
                put(tag, s, j, -1.0, &p, rj, mode, True)


cdef inline void walk(model_t* tag, sink_t* s, const State* st, const int* row, const entry_t* ent,
               Py_ssize_t e0, Py_ssize_t e1, int rule, int mode, int bound) noexcept nogil:
    """Evaluate list entries e0..e1 (row[e] their row particle) under a write rule."""
    cdef Ctx cx
    cdef Slab b
    make_ctx(st, &cx)
    # a copy of the slab loop per pair of constants: uniform systems (every
    # reference scene) read no radius or mass per pair, and a Hooke law pays no
    # branch for Hertz's factor (the recorder evaluates no law)
    if sink_t is Recorder or not cx.hertz:
        if cx.uniform:
            walk_slabs(tag, s, st, &cx, &b, row, ent, e0, e1, rule, mode, bound, True, False)
        else:
            walk_slabs(tag, s, st, &cx, &b, row, ent, e0, e1, rule, mode, bound, False, False)
    elif cx.uniform:
        walk_slabs(tag, s, st, &cx, &b, row, ent, e0, e1, rule, mode, bound, True, True)
    else:
        walk_slabs(tag, s, st, &cx, &b, row, ent, e0, e1, rule, mode, bound, False, True)


cdef inline void walk_slabs(model_t* tag, sink_t* s, const State* st, const Ctx* cx, Slab* b,
                            const int* row, const entry_t* ent, Py_ssize_t e0, Py_ssize_t e1,
                            int rule, int mode, int bound, bint uniform,
                            bint hertz) noexcept nogil:
    """walk's slab loop, on walk's slab."""
    cdef Py_ssize_t e = e0, stop
    if sink_t is Recorder:
        s.entries += e1 - e0
    while e < e1:
        stop = e + SLAB if e + SLAB < e1 else e1
        slab_fill(s, cx, row, ent, e, stop, b, uniform)
        slab_forces(tag, s, cx, st, b, rule, mode, bound, uniform, hertz)
        e = stop


cdef inline void block_cells(const State* st, int c, int* q) noexcept nogil:
    """q[o] = cell C + o for block corner C and offset o in {0,1}^3, or -1 outside a walled axis.

    One division per axis for all eight (they are per block, at every plan).
    """
    cdef int a, o
    cdef int lo[3]
    cdef int up[3]
    cdef int stride[3]
    for a in range(3):
        lo[a] = cell_coord(st, c, a)
        stride[a] = st.cs[a]
    for a in range(3):
        up[a] = lo[a] + 1
        if up[a] >= st.nc[a]:
            up[a] = 0 if st.periodic[a] else -1
    for o in range(8):
        q[o] = 0
        for a in range(3):
            if (o >> a) & 1:
                if up[a] < 0:
                    q[o] = -1
                    break
                q[o] += up[a] * stride[a]
            else:
                q[o] += lo[a] * stride[a]


cdef enum:
    # pieces per chunk and colour: the unit a thread takes, its own chunk's first,
    # then what is left of the others' (blocks of one colour write disjoint cells,
    # so any thread may run any piece, and results do not depend on which does)
    PIECES = 6

# where each piece of a chunk ends, as a share of the chunk: large pieces first, so
# that what another thread may take at the end is small
cdef double PIECE_END[6]
PIECE_END[:] = [0.4, 0.65, 0.8, 0.9, 0.96, 1.0]


cdef void colour_piece(model_t* tag, sink_t* s, const State* st, int k, int p, int T) noexcept nogil:
    """Piece p (of PIECES T) of colour k: a run of whole blocks of the colour sweep.

    The sweep holds, block by block, the (i, o) segments of the half list; the
    segment o of i holds the pairs of block C = cell(i) - o, so a block writes
    only cells C + {0,1}^3.
    """
    cdef const int* cut = st.cchunk + k * (PIECES * T + 1)
    walk(tag, s, st, st.mrow, st.ment, cut[p], cut[p + 1], W_REACT, PLAIN, 0)


cdef void reduce_private(model_t* tag, sink_t* s, const State* st, int a, int b,
                         int T) noexcept nogil:
    """F[k] += buffer_t[k] for k in a..b, over the chunks t whose buffer holds k, in chunk order.

    Chunk t's buffer holds its two bands (private_band): the partners beyond its own rows.
    """
    cdef int t, h, k, lo, hi
    cdef double* B
    for t in range(T):
        for h in range(0, 4, 2):
            lo = st.band[4 * t + h] if st.band[4 * t + h] > a else a
            hi = st.band[4 * t + h + 1] if st.band[4 * t + h + 1] < b else b
            if sink_t is Recorder:
                for k in range(lo, hi):
                    record(s, k, PLAIN)
            else:
                B = st.pbuf + <Py_ssize_t>t * 3 * st.n
                for k in range(3 * lo, 3 * hi):
                    s.F[k] += B[k]
                if model_t is Frictional:
                    B = st.ptq + <Py_ssize_t>t * 3 * st.n
                    for k in range(3 * lo, 3 * hi):
                        s.TQ[k] += B[k]


cdef void chunk_work(model_t* tag, sink_t* s, const State* st, int method, int ch,
                     int T) noexcept nogil:
    """One chunk of a particle-chunked method: the unit a thread executes."""
    cdef int a, b
    cdef Py_ssize_t e0, e1
    if method == FULL:
        walk(tag, s, st, st.frow, st.fent, st.foff[st.fc[ch]], st.foff[st.fc[ch + 1]],
             W_OWN, PLAIN, 0)
        return
    # the half-list methods: chunk ch holds rows pc[ch]..pc[ch + 1]
    a = st.pc[ch]
    b = st.pc[ch + 1]
    e0 = st.seg[8*a]
    e1 = st.seg[8*b]
    if method == CRITICAL:
        walk(tag, s, st, st.hrow, st.hent, e0, e1, W_LOCKED, LOCK, 0)
    elif method == BOUNDARY:
        walk(tag, s, st, st.hrow, st.hent, e0, e1, W_BOUNDARY, PLAIN, 0)
    elif method == HYBRID:
        walk(tag, s, st, st.hrow, st.hent, e0, e1, W_SPLIT, PLAIN, b)
        walk(tag, s, st, st.rrow, st.rent, st.roff[a], st.roff[b], W_OWN, PLAIN, 0)
    elif method == ATOMIC:
        walk(tag, s, st, st.hrow, st.hent, e0, e1, W_REACT, ATOM, 0)
    elif method == PRIVATE:
        walk(tag, s, st, st.hrow, st.hent, e0, e1, W_BUFFERED, PLAIN, 0)
    else:
        # the unprotected test variant
        walk(tag, s, st, st.hrow, st.hent, e0, e1, W_REACT, PLAIN, 0)


# ---------------------------------------------------------------- force phase

cdef void zero_private_bands(model_t* tag, State* st, int ch) noexcept nogil:
    """Zero the part of chunk ch's buffer it writes: its two bands of partners."""
    cdef int h
    cdef Py_ssize_t lo, m
    for h in range(0, 4, 2):
        lo = <Py_ssize_t>ch * 3 * st.n + 3 * <Py_ssize_t>st.band[4 * ch + h]
        m = 3 * (<Py_ssize_t>st.band[4 * ch + h + 1] - st.band[4 * ch + h])
        if m > 0:
            memset(st.pbuf + lo, 0, m * sizeof(double))
            if model_t is Frictional:
                memset(st.ptq + lo, 0, m * sizeof(double))


cdef void pair_worker(model_t* tag, State* st, int method, int T, int tid, int nth) noexcept nogil:
    """One thread's share of the force phase.

    Runs as a function so that every local is private to the calling thread
    (Cython does not privatise structs or variables written through pointers).
    """
    cdef int ch, k, u, p
    cdef int* take
    cdef Direct d
    cdef Py_ssize_t lo, hi
    cdef Py_ssize_t n3 = 3 * <Py_ssize_t>st.n
    # busy time without the waits at this phase's inner barriers (LAMMPS's thread
    # timing breakdown measures the same): what a thread's imbalance is made of
    cdef double t0 = dp_now(), busy = 0.0
    d.F = st.f
    d.TQ = st.tq
    d.BF = NULL
    d.BTQ = NULL
    d.lo = 0
    d.hi = st.n
    if method == COLOUR:
        for k in range(st.ncol):
            # this thread's chunks first, then the others' from the next one on:
            # a thread delayed by the machine leaves its pieces to the others
            for u in range(T):
                ch = (tid + u) % T
                take = st.ctake + 16 * (<Py_ssize_t>k * T + ch)
                while True:
                    p = dp_fetch_inc(take)
                    if p >= PIECES:
                        break
                    colour_piece(tag, &d, st, k, ch * PIECES + p, T)
            busy += dp_now() - t0
            dp_barrier()
            t0 = dp_now()
            # nobody takes colour k's pieces again before the next step's barriers
            ch = tid
            while ch < T:
                st.ctake[16 * (<Py_ssize_t>k * T + ch)] = 0
                ch = ch + nth
    elif method == PRIVATE:
        ch = tid
        while ch < T:
            if st.pbuf != NULL:
                zero_private_bands(tag, st, ch)
                d.BF = st.pbuf + <Py_ssize_t>ch * n3
                if model_t is Frictional:
                    d.BTQ = st.ptq + <Py_ssize_t>ch * n3
            d.lo = st.pc[ch]
            d.hi = st.pc[ch + 1]
            chunk_work(tag, &d, st, method, ch, T)
            ch = ch + nth
        if T > 1:
            busy += dp_now() - t0
            dp_barrier()
            t0 = dp_now()
            d.lo = 0
            d.hi = st.n
            ch = tid
            while ch < T:
                reduce_private(tag, &d, st, st.pc[ch], st.pc[ch + 1], T)
                ch = ch + nth
    else:
        ch = tid
        while ch < T:
            chunk_work(tag, &d, st, method, ch, T)
            ch = ch + nth
    st.tbusy[8 * tid] += busy + (dp_now() - t0)


cdef inline void thread_range(Py_ssize_t n, int tid, int nth, Py_ssize_t* lo,
                              Py_ssize_t* hi) noexcept nogil:
    """Static block of 0..n for thread tid of nth (plain loops, no prange bookkeeping)."""
    cdef Py_ssize_t chunk = (n + nth - 1) // nth
    lo[0] = tid * chunk if tid * chunk < n else n
    hi[0] = lo[0] + chunk if lo[0] + chunk < n else n


cdef inline void team_range(const State* st, int tid, int nth, Py_ssize_t* lo,
                            Py_ssize_t* hi) noexcept nogil:
    """Thread tid's particles in the per-particle phases of a step (see balance_step)."""
    if st.ib_n == nth:
        lo[0] = st.ib[tid]
        hi[0] = st.ib[tid + 1]
    else:
        thread_range(st.n, tid, nth, lo, hi)


cdef enum:
    BALANCE_EVERY = 16   # steps between two moves of the per-particle split


cdef void balance_step(State* st, int nth) noexcept nogil:
    """Move the per-particle split toward equal time per thread, every BALANCE_EVERY steps.

    Thread 0 calls it between barriers, once per step.  Equal particle counts do
    not take equal time: the rows next to another thread's chunk are read by both
    cores every step, and writing them costs their owner cache misses (at 2 threads
    on settle small, thread 1 took 2.5x thread 0's time for the same drift).  The
    new share of each thread is proportional to its measured particles per second,
    half-way from the old one.  Results do not depend on the split: each particle's
    update is its own.
    """
    cdef int t
    cdef double sp[1024]
    cdef double total = 0.0, c, acc = 0.0
    cdef Py_ssize_t lo, hi
    if st.ib_n != nth:
        # start from team_range's equal split
        for t in range(nth):
            thread_range(st.n, t, nth, &lo, &hi)
            st.ib[t] = <int>lo
        st.ib[nth] = st.n
        st.ib_n = nth
        st.ib_steps = 0
        for t in range(nth):
            st.itime[8 * t] = 0.0
        return
    st.ib_steps += 1
    if st.ib_steps < BALANCE_EVERY:
        return
    st.ib_steps = 0
    for t in range(nth):
        c = st.ib[t + 1] - st.ib[t]
        if c < 1.0 or not (st.itime[8 * t] > 0.0):
            # a thread without particles or time gives no speed: keep the split
            for t in range(nth):
                st.itime[8 * t] = 0.0
            return
        sp[t] = c / st.itime[8 * t]
        total += sp[t]
    for t in range(nth):
        acc += 0.5 * (st.ib[t + 1] - st.ib[t]) + 0.5 * st.n * sp[t] / total
        st.itime[8 * t] = 0.0
        if t + 1 < nth:
            # whole cache lines of positions (8 particles: 3 lines) to each thread
            st.ib[t + 1] = (<int>(acc + 0.5) + 4) // 8 * 8
            if st.ib[t + 1] <= st.ib[t]:
                st.ib[t + 1] = st.ib[t] + 1
    st.ib[nth] = st.n
    for t in range(nth - 1, 0, -1):
        if st.ib[t] >= st.ib[t + 1]:
            st.ib[t] = st.ib[t + 1] - 1


cdef enum:
    # particles per block of the per-particle phases: a block's positions, velocities,
    # forces and reference positions (24 KB) stay in L1 between the sweeps over it, so
    # beds larger than the caches read them from memory once per phase, not per sweep
    IBLOCK = 256


cdef inline void kick_factors(const State* st, double* dtfm, double* dti) noexcept nogil:
    """The kicks' dt/(2m) and rotational factor of particle 0, for uniform systems.

    The same expressions as per particle, so a uniform system's results do not
    depend on which path computed them.
    """
    cdef double dtf = 0.5 * st.dt
    dtfm[0] = dtf / st.mass[0]
    dti[0] = (dtf / 0.4) / (st.rad[0] * st.rad[0] * st.mass[0])


cdef void kick_drift(model_t* tag, State* st, int tid, int nth) noexcept nogil:
    """LAMMPS fix nve/sphere initial_integrate: half kick, drift, rotational half kick.

    Also notes in moved[tid] whether a particle of this thread moved more than half
    the skin since the last list build (one sweep instead of a second pass), and
    reports a centre that crossed a wall plane: the wall law would push it further
    out, so it has left the box.
    """
    cdef Py_ssize_t i, k, lo, hi, b0, b1
    cdef int w, a, out, moved = 0
    cdef double wlo, whi
    cdef bint uniform = st.uniform_mass, uniform_rot = st.uniform_inertia
    cdef double dtf = 0.5 * st.dt, dt = st.dt, dtfm, dti
    cdef double lim = 0.25 * st.skin * st.skin
    # a drift of at most the smallest diameter per sphere cannot carry two spheres
    # through each other head-on between two steps' contact tests (that needs a
    # relative drift of 2 (r_i + r_j) >= 2 dmin), nor would it go unnoticed
    cdef double fast2 = (st.dmin / dt) * (st.dmin / dt)
    cdef double dtfm0, dti0
    cdef int fast = 0
    cdef double* x = st.x
    cdef double* v = st.v
    cdef double* om = st.om
    cdef double* f = st.f
    cdef double* tq = st.tq
    cdef const double* x0 = st.x0
    cdef const double* m = st.kmass
    cdef const double* r = st.rad
    team_range(st, tid, nth, &lo, &hi)
    if hi <= lo:
        st.moved[tid] = 0
        return
    kick_factors(st, &dtfm0, &dti0)
    b0 = lo
    while b0 < hi:
        b1 = b0 + IBLOCK if b0 + IBLOCK < hi else hi
        # component by component: with uniform masses (the test is hoisted out of
        # the loop) the compiler vectorises these sweeps
        # the forces are zeroed here, once read, for the pair loop to accumulate
        # into (no separate pass over them)
        for k in range(3 * b0, 3 * b1):
            dtfm = dtfm0 if uniform else dtf / m[k // 3]
            v[k] += dtfm * f[k]
            f[k] = 0.0
            x[k] += dt * v[k]
        if model_t is Frictional:
            for k in range(3 * b0, 3 * b1):
                dti = dti0 if uniform_rot else (dtf / 0.4) / (r[k // 3] * r[k // 3] * m[k // 3])
                om[k] += dti * tq[k]
                tq[k] = 0.0
        for i in range(b0, b1):
            moved |= moved_far(x + 3 * i, x0 + 3 * i, lim)
            fast |= v[3*i] * v[3*i] + v[3*i+1] * v[3*i+1] + v[3*i+2] * v[3*i+2] > fast2
        if fast:
            # rare: report each (the lowest id is kept, on any team)
            for i in range(b0, b1):
                if v[3*i] * v[3*i] + v[3*i+1] * v[3*i+1] + v[3*i+2] * v[3*i+2] > fast2:
                    set_err(st, E_FAST, <int>i, 0, dt * norm3(v + 3 * i))
            fast = 0
        for w in range(st.nwall):
            a = st.wall_axis[w]
            wlo = st.lo[a] if st.has_lo[a] else -INFINITY
            whi = st.hi[a] if st.has_hi[a] else INFINITY
            out = 0
            for i in range(b0, b1):
                out |= (x[3*i+a] < wlo) | (x[3*i+a] > whi)
            if out:
                # rare: name the particle
                for i in range(b0, b1):
                    if x[3*i+a] < wlo or x[3*i+a] > whi:
                        set_err(st, E_ESCAPED, <int>i, a, x[3*i+a])
        b0 = b1
    st.moved[tid] = moved


cdef void external_kick(model_t* tag, State* st, int tid, int nth, bint kick) noexcept nogil:
    """Walls (LAMMPS fix wall/gran hooke, one per walled axis, nearer side), gravity,
    then (kick) LAMMPS final_integrate with a check for non-finite velocities.

    One sweep per wall, then one for gravity, then the kick component by component:
    each particle gets its forces in the same order as in LAMMPS (walls by axis,
    then gravity).
    """
    cdef Py_ssize_t i, lo, hi, b0, b1
    cdef int w, a, bad = 0
    cdef bint haslo, hashi, uniform = st.uniform_mass, uniform_rot = st.uniform_inertia
    cdef double* f = st.f
    cdef double* v = st.v
    cdef double* om = st.om
    cdef double d, del1, del2, wlo, whi, m, r, sv, dtfm0, dti0, m0, r0
    cdef double e[3]
    cdef double gx = st.grav[0], gy = st.grav[1], gz = st.grav[2]
    cdef double* fi
    cdef double* vi
    cdef double* wi
    cdef double* ti
    cdef Pair p
    cdef Ctx cx
    make_ctx(st, &cx)
    team_range(st, tid, nth, &lo, &hi)
    if hi <= lo:
        return
    kick_factors(st, &dtfm0, &dti0)
    # uniform systems read no per-particle mass or radius
    m0 = st.mass[0]
    r0 = st.rad[0]
    b0 = lo
    while b0 < hi:
        b1 = b0 + IBLOCK if b0 + IBLOCK < hi else hi
        for w in range(st.nwall):
            a = st.wall_axis[w]
            haslo = st.has_lo[a]
            hashi = st.has_hi[a]
            wlo = st.lo[a]
            whi = st.hi[a]
            for i in range(b0, b1):
                r = r0 if uniform_rot else st.rad[i]
                del1 = st.x[3*i+a] - wlo if haslo else 1e300
                del2 = whi - st.x[3*i+a] if hashi else 1e300
                d = del1 if del1 < del2 else -del2
                if d*d > r*r:
                    continue
                if d*d < 0.25*r*r:
                    # deeper than half the radius, as a pair's overlap test; at d = 0
                    # the wall's normal is undefined (and the force left out)
                    set_err(st, E_WALL, <int>i, a, r - fabs(d))
                    if d == 0.0:
                        continue
                # the wall is a body of infinite mass at rest: m_eff = m, no spin
                m = m0 if uniform else st.mass[i]
                vi = st.v + 3 * i
                fi = st.f + 3 * i
                e[0] = 0.0; e[1] = 0.0; e[2] = 0.0
                e[a] = d
                if model_t is Frictionless:
                    hooke(tag, &cx, e[0], e[1], e[2], d*d, fabs(d), r, m, r,
                          vi[0], vi[1], vi[2], 0.0, 0.0, 0.0, cx.hertz, &p)
                else:
                    wi = st.om + 3 * i
                    ti = st.tq + 3 * i
                    hooke(tag, &cx, e[0], e[1], e[2], d*d, fabs(d), r, m, r,
                          vi[0], vi[1], vi[2], r * wi[0], r * wi[1], r * wi[2], cx.hertz, &p)
                    ti[0] -= r * p.tx
                    ti[1] -= r * p.ty
                    ti[2] -= r * p.tz
                fi[0] += p.fx
                fi[1] += p.fy
                fi[2] += p.fz
        for i in range(b0, b1):
            m = m0 if uniform else st.mass[i]
            fi = f + 3 * i
            fi[0] += m * gx
            fi[1] += m * gy
            fi[2] += m * gz
        if kick:
            bad |= final_kick(tag, st, b0, b1, dtfm0, dti0)
        b0 = b1
    if bad:
        # rare: report each non-finite particle of this thread (the lowest id is kept)
        for i in range(lo, hi):
            bad = not_finite3(v + 3 * i)
            sv = fabs(v[3*i]) + fabs(v[3*i+1]) + fabs(v[3*i+2])
            if model_t is Frictional:
                bad = bad or not_finite3(om + 3 * i)
                sv = sv + fabs(om[3*i]) + fabs(om[3*i+1]) + fabs(om[3*i+2])
            if bad:
                set_err(st, E_NONFINITE, <int>i, 0, sv)


cdef inline int final_kick(model_t* tag, State* st, Py_ssize_t b0, Py_ssize_t b1,
                           double dtfm0, double dti0) noexcept nogil:
    """LAMMPS final_integrate for particles b0..b1; nonzero if a velocity is not finite.

    Component sweeps, as in kick_drift: with uniform masses they vectorise, and so
    does the test as a double blend (an int flag made gcc give up on the loop).
    """
    cdef Py_ssize_t k
    cdef double bad = 0.0
    cdef bint uniform = st.uniform_mass, uniform_rot = st.uniform_inertia
    cdef double dtf = 0.5 * st.dt, dtfm, dti, r
    cdef double* v = st.v
    cdef double* om = st.om
    cdef const double* f = st.f
    cdef const double* tq = st.tq
    cdef const double* mass = st.kmass
    cdef const double* rad = st.rad
    for k in range(3 * b0, 3 * b1):
        dtfm = dtfm0 if uniform else dtf / mass[k // 3]
        v[k] += dtfm * f[k]
        bad = bad if fabs(v[k]) < 1e300 else 1.0
    if model_t is Frictional:
        for k in range(3 * b0, 3 * b1):
            r = rad[0] if uniform_rot else rad[k // 3]
            dti = dti0 if uniform_rot else (dtf / 0.4) / (r * r * mass[k // 3])
            om[k] += dti * tq[k]
            bad = bad if fabs(om[k]) < 1e300 else 1.0
    return bad != 0.0


cdef inline double norm3(const double* a) noexcept nogil:
    """|a[0:3]| without overflow of the squares (a speed of 1e200 is reported as such)."""
    cdef double s = fmax(fabs(a[0]), fmax(fabs(a[1]), fabs(a[2])))
    if s == 0.0 or s != s:
        return s
    return s * sqrt((a[0] / s) * (a[0] / s) + (a[1] / s) * (a[1] / s) + (a[2] / s) * (a[2] / s))


cdef inline bint not_finite3(const double* a) noexcept nogil:
    """Whether a component of a[0:3] is NaN or beyond +-1e300 (the kick's test)."""
    return not (fabs(a[0]) < 1e300 and fabs(a[1]) < 1e300 and fabs(a[2]) < 1e300)


# ---------------------------------------------------------------- neighbour search

cdef int OFFS[27][3]
cdef int OSTART[9]


cdef void init_offsets():
    """The 27 cell offsets d grouped by block offset o: o_a = 1 exactly when d_a = -1."""
    cdef int o, k = 0, dx, dy, dz
    for o in range(8):
        OSTART[o] = k
        for dz in range(-1, 2):
            for dy in range(-1, 2):
                for dx in range(-1, 2):
                    if ((dx == -1) == ((o & 1) != 0) and (dy == -1) == ((o & 2) != 0)
                            and (dz == -1) == ((o & 4) != 0)):
                        OFFS[k][0] = dx; OFFS[k][1] = dy; OFFS[k][2] = dz
                        k += 1
    OSTART[8] = k

init_offsets()


cdef enum:
    NO_IMAGE = 13    # image-shift code of (0, 0, 0)


cdef inline int neighbour_cell(const State* st, int cx, int cy, int cz, int k,
                               entry_t* code) noexcept nogil:
    """Cell (cx,cy,cz) + OFFS[k] with its periodic image code, or -1 beyond a wall side."""
    cdef int q[3]
    cdef int s[3]
    cdef int a
    q[0] = cx + OFFS[k][0]; q[1] = cy + OFFS[k][1]; q[2] = cz + OFFS[k][2]
    for a in range(3):
        s[a] = 0
        if q[a] < 0:
            if not st.periodic[a]: return -1
            q[a] += st.nc[a]; s[a] = -1
        elif q[a] >= st.nc[a]:
            if not st.periodic[a]: return -1
            q[a] -= st.nc[a]; s[a] = 1
    code[0] = <entry_t>((s[0] + 1) * 9 + (s[1] + 1) * 3 + (s[2] + 1))
    return cell_index(st, q[0], q[1], q[2])


cdef inline void buf_push(EntryBuf* b, entry_t e, int* err) noexcept nogil:
    cdef entry_t* q
    if b.len == b.cap:
        # only this allocation's failure stops the pushes: another error (an overlap
        # report of any thread) must not drop entries whose rows are counted
        q = <entry_t*>try_realloc(b.p, (2 * b.cap + 4096) * sizeof(entry_t))
        if q == NULL:
            err[0] = E_NOMEM
            return
        b.p = q
        b.cap = 2 * b.cap + 4096
    b.p[b.len] = e
    b.len += 1


cdef inline int candidate_room(EntryBuf* b, Py_ssize_t need, int* err) noexcept nogil:
    """Room for `need` candidates in b's scratch columns; -1 when out of memory."""
    if need <= b.ccap:
        return 0
    b.ccap = need + need // 2 + 64
    b.cd = <double*>grow(b.cd, 8 * b.ccap * sizeof(double), err)
    b.ci = <entry_t*>grow(b.ci, 2 * b.ccap * sizeof(entry_t), err)
    b.co = <unsigned char*>grow(b.co, b.ccap, err)
    if err[0] == E_NOMEM:
        b.ccap = 0
        return -1
    return 0


cdef void scan_cells(State* st, int c0, int c1, bint half, int* rowcount, EntryBuf* out,
                     int* err) noexcept nogil:
    """Partners within contact distance + skin for the particles of cells c0..c1, one pass.

    half: pairs j > i only, grouped per row by block offset o (rowcount[8 i + o + 1]
    gets the group sizes); full: every j != i (rowcount[i + 1] gets the row size).
    Entries are appended to `out` in row order.  In cell-sorted order every j > i
    lies in the row's own cell or a higher one, so the half scan visits 14 cells.

    A cell's candidates (the particles of its neighbour cells, in block-offset
    order) are gathered once into columns, then each of its rows runs one loop over
    all of them that keeps partners without a branch: a loop per neighbour cell
    held ~3 candidates and mispredicted its exit, and about one candidate in eight
    is kept, so a branch per candidate mispredicted too.  The image shifts are
    columns too (the same for one neighbour cell's candidates) so that the loop
    loads no shift through the entry's code.

    err is this chunk's own out-of-memory flag (set to E_NOMEM); overlaps found
    go to st.err through set_err.
    """
    cdef int c, cx, cy, cz, k, nq, i, j, q, h, nh, o
    cdef Py_ssize_t m, ncand, cap, before
    cdef int qcell[27]
    cdef int qo[27]
    cdef entry_t qcode[27]
    cdef entry_t code
    cdef double xi, yi, zi, ri, rj, dx, dy, dz, rsq, cut, deep, sx, sy, sz
    cdef double skin = st.skin
    cdef const double* x = st.x
    cdef const double* rad = st.rad
    cdef const int* start = st.cell_start
    cdef double *X
    cdef double *Y
    cdef double *Z
    cdef double *SX
    cdef double *SY
    cdef double *SZ
    cdef double *R
    cdef double *D
    cdef entry_t *J
    cdef int *H
    cdef unsigned char *G
    cdef bint keep, interior
    cdef int dlin[27]
    cdef int* tch = st.touch if half else st.ftouch
    for k in range(27):
        dlin[k] = cell_index(st, OFFS[k][0], OFFS[k][1], OFFS[k][2])
    for c in range(c0, c1):
        if start[c] == start[c + 1]:
            continue
        cx = cell_coord(st, c, 0)
        cy = cell_coord(st, c, 1)
        cz = cell_coord(st, c, 2)
        nq = 0
        ncand = 0
        # cells off the grid's faces reach their 26 neighbours without wrap or test
        interior = (0 < cx < st.nc[0] - 1) and (0 < cy < st.nc[1] - 1) and (0 < cz < st.nc[2] - 1)
        for o in range(8):
            for k in range(OSTART[o], OSTART[o + 1]):
                if interior:
                    q = c + dlin[k]
                    code = NO_IMAGE
                else:
                    q = neighbour_cell(st, cx, cy, cz, k, &code)
                if q < 0 or (half and q < c) or start[q] == start[q + 1]:
                    continue
                qcell[nq] = q; qcode[nq] = code; qo[nq] = o
                nq += 1
                ncand += start[q + 1] - start[q]
        if candidate_room(out, ncand, err) < 0:
            return
        cap = out.ccap
        X = out.cd; Y = X + cap; Z = Y + cap; SX = Z + cap; SY = SX + cap; SZ = SY + cap
        R = SZ + cap; D = R + cap
        J = out.ci; H = <int*>(J + cap)
        G = out.co
        m = 0
        for k in range(nq):
            q = qcell[k]
            code = qcode[k]
            sx = st.shift[3*code]; sy = st.shift[3*code+1]; sz = st.shift[3*code+2]
            for j in range(start[q], start[q + 1]):
                X[m] = x[3*j]; Y[m] = x[3*j+1]; Z[m] = x[3*j+2]
                SX[m] = sx; SY[m] = sy; SZ[m] = sz
                R[m] = rad[j]
                J[m] = (<entry_t>j << 5) | code
                G[m] = <unsigned char>qo[k]
                m += 1
        for i in range(start[c], start[c + 1]):
            xi = x[3*i]; yi = x[3*i+1]; zi = x[3*i+2]; ri = rad[i]
            before = out.len
            nh = 0
            for m in range(ncand):
                # the same expression as the pair loop's distance
                dx = xi - X[m] - SX[m]
                dy = yi - Y[m] - SY[m]
                dz = zi - Z[m] - SZ[m]
                rsq = dx*dx + dy*dy + dz*dz
                cut = ri + R[m] + skin
                j = <int>(J[m] >> 5)
                keep = (rsq < cut * cut) & ((j > i) if half else (j != i))
                H[nh] = <int>m
                D[nh] = rsq
                nh += keep
            for h in range(nh):
                m = H[h]
                rsq = D[h]
                buf_push(out, J[m], err)
                rj = R[m]
                tch[i + 1] += rsq < (ri + rj) * (ri + rj)
                if half:
                    j = <int>(J[m] >> 5)
                    rowcount[8*i + G[m] + 1] += 1
                    # overlap beyond half the smaller radius: centres closer than
                    # ri + rj - min(ri, rj) / 2
                    deep = ri + rj - 0.5 * (ri if ri < rj else rj)
                    if rsq < deep * deep:
                        set_err(st, E_OVERLAP, i, j, ri + rj - sqrt(rsq))
            if not half:
                rowcount[i + 1] = <int>(out.len - before)


cdef void place_entries(State* st, bint half, int i0, int i1, const EntryBuf* b) noexcept nogil:
    """Copy a chunk's entries (rows i0..i1) into the list and note each entry's row."""
    cdef int* off = st.seg if half else st.foff
    cdef int stride = 8 if half else 1
    cdef int* row = st.hrow if half else st.frow
    cdef int i
    cdef Py_ssize_t e
    if b.len:
        memcpy((st.hent if half else st.fent) + off[stride * i0], b.p, b.len * sizeof(entry_t))
    for i in range(i0, i1):
        for e in range(off[stride * i], off[stride * (i + 1)]):
            row[e] = i


cdef void forget_capacities(State* st) noexcept nogil:
    """After a failed allocation: every capacity to 0 and the lists empty and stale.

    A growth raises its capacity before it allocates, so after a failure some
    capacities overstate their arrays, and the lists may be half built (offsets
    past their entries).  With the capacities at 0 every array is grown again
    before it is used; the empty list keeps the introspection calls in bounds
    until the next step or force evaluation rebuilds it.
    """
    cdef int t
    st.ccap = 0
    st.hist_cap = 0
    st.hcap = 0
    st.fcap = 0
    st.rcap = 0
    st.pcap = 0
    st.mcap = 0
    st.bcap = 0
    st.pT = -1
    for t in range(st.nbuf):
        st.bufs[t].cap = 0
        st.bufs[t].len = 0
        st.bufs[t].ccap = 0
    memset(st.seg, 0, (8 * <Py_ssize_t>st.n + 1) * sizeof(int))
    memset(st.foff, 0, (<Py_ssize_t>st.n + 1) * sizeof(int))
    memset(st.touch, 0, (<Py_ssize_t>st.n + 1) * sizeof(int))
    memset(st.ftouch, 0, (<Py_ssize_t>st.n + 1) * sizeof(int))
    for t in range(8):
        st.plan_version[t] = -1
    st.full_version = -1
    st.list_version += 1
    st.stale = 1


cdef inline bint fatal(int err) noexcept nogil:
    """Errors after which the lists cannot be used (an overlap report is not one)."""
    return err == E_NOMEM or err == E_LISTSIZE


cdef int team_prepare(State* st, int T) noexcept nogil:
    """Scratch a thread team needs for rebuilds on T chunks, allocated before it starts."""
    st.ext = <double*>grow(st.ext, 6 * (T + 1) * sizeof(double), &st.err)
    st.tsum = <Py_ssize_t*>grow(st.tsum, 2 * (T + 1) * sizeof(Py_ssize_t), &st.err)
    if st.err != E_NOMEM and T > st.nbuf:
        st.bufs = <EntryBuf*>grow(st.bufs, T * sizeof(EntryBuf), &st.err)
        st.lchunk = <int*>grow(st.lchunk, (T + 1) * sizeof(int), &st.err)
        if st.err != E_NOMEM:
            memset(st.bufs + st.nbuf, 0, (T - st.nbuf) * sizeof(EntryBuf))
            st.nbuf = T
    return -1 if st.err == E_NOMEM else 0


cdef inline void list_chunk_rows(const State* st, int ch, Py_ssize_t* i0, Py_ssize_t* i1) noexcept nogil:
    """Rows of the list build's chunk ch (the particles of its cells)."""
    i0[0] = st.cell_start[st.lchunk[ch]]
    i1[0] = st.cell_start[st.lchunk[ch + 1]]


cdef void build_list_team(State* st, int T, bint half, int tid, int nth) noexcept nogil:
    """One thread's share of building the half list (seg/hent) or the full list (foff/fent).

    T cell chunks, balanced by particle count, are scanned round-robin; each
    thread zeroes, counts and prefix-sums the offsets of its chunks' rows, and
    thread 0 cuts the chunks and allocates between barriers.  Ends without a
    barrier; fatal errors are left in st.err.
    """
    cdef int ch, c, n = st.n
    cdef int* off = st.seg if half else st.foff
    cdef int* tch = st.touch if half else st.ftouch
    cdef int stride = 8 if half else 1
    cdef Py_ssize_t e, i0, i1, total, base, tbase
    cdef Py_ssize_t* tsum = st.tsum
    if tid == 0:
        balanced_chunks(st.cell_start, 1, NULL, 1.0, st.ncell, T, st.lchunk)
        off[0] = 0
        tch[0] = 0
    dp_barrier()
    ch = tid
    while ch < T:
        # chunk ch's scan writes only its own rows' counts
        list_chunk_rows(st, ch, &i0, &i1)
        memset(off + stride * i0 + 1, 0, stride * (i1 - i0) * sizeof(int))
        memset(tch + i0 + 1, 0, (i1 - i0) * sizeof(int))
        st.bufs[ch].len = 0
        st.bufs[ch].nomem = 0
        scan_cells(st, st.lchunk[ch], st.lchunk[ch + 1], half, off, &st.bufs[ch],
                   &st.bufs[ch].nomem)
        ch = ch + nth
    dp_barrier()
    for c in range(T):
        if st.bufs[c].nomem:
            # every thread reads the same flags and returns; only thread 0 writes
            if tid == 0:
                st.err = E_NOMEM
            return
    ch = tid
    while ch < T:
        list_chunk_rows(st, ch, &i0, &i1)
        tsum[2 * ch] = st.bufs[ch].len
        tsum[2 * ch + 1] = 0
        for e in range(i0, i1):
            tsum[2 * ch + 1] += tch[e + 1]
        ch = ch + nth
    dp_barrier()
    total = 0
    for c in range(T):
        total += tsum[2 * c]
    if total > 2147483647:
        if tid == 0:
            st.err = E_LISTSIZE
    else:
        # offsets of this thread's chunks, after the entries of all chunks before
        ch = tid
        while ch < T:
            list_chunk_rows(st, ch, &i0, &i1)
            base = 0
            tbase = 0
            for c in range(ch):
                base += tsum[2 * c]
                tbase += tsum[2 * c + 1]
            for e in range(stride * i0, stride * i1):
                base += off[e + 1]
                off[e + 1] = <int>base
            for e in range(i0, i1):
                tbase += tch[e + 1]
                tch[e + 1] = <int>tbase
            ch = ch + nth
        if tid == 0:
            if half:
                if total > st.hcap:
                    st.hcap = total + total // 2 + 64
                    st.hent = <entry_t*>grow(st.hent, st.hcap * sizeof(entry_t), &st.err)
                    st.hrow = <int*>grow(st.hrow, st.hcap * sizeof(int), &st.err)
            else:
                if total > st.fcap:
                    st.fcap = total + total // 2 + 64
                    st.fent = <entry_t*>grow(st.fent, st.fcap * sizeof(entry_t), &st.err)
                    st.frow = <int*>grow(st.frow, st.fcap * sizeof(int), &st.err)
    dp_barrier()
    if fatal(st.err):
        return
    ch = tid
    while ch < T:
        list_chunk_rows(st, ch, &i0, &i1)
        place_entries(st, half, <int>i0, <int>i1, &st.bufs[ch])
        ch = ch + nth


cdef int build_list(State* st, int T, bint half) noexcept nogil:
    """Build the half list (seg/hent) or the full list (foff/fent) on T cell chunks."""
    cdef int tid, nth
    if team_prepare(st, T) < 0:
        return -1
    with parallel(num_threads=team_size(T)):
        tid = omp_get_thread_num()
        nth = omp_get_num_threads()
        build_list_team(st, T, half, tid, nth)
    return -1 if fatal(st.err) else 0


cdef void cell_order(State* st) noexcept nogil:
    """Make the axis with the most cells the outermost of the cell index (ties: z, y, x).

    Row chunks are runs of outer-axis layers, and every chunk boundary is a layer
    whose rows one thread reads and another writes (private buffers them, hybrid
    and critical-boundary lock them).  More layers mean thinner interfaces: a bed
    wider than it is deep is cut across its width, and at 16 chunks the 64,000
    sphere settle bed (32 x 32 x 20 cells) buffers half as many rows as when cut
    by height, with chunks as even as its uniform columns.  The other two axes
    keep their x, y, z order inside.
    """
    cdef int a, k = 0
    cdef int inner[2]
    st.outer = 2
    if st.nc[1] > st.nc[st.outer]:
        st.outer = 1
    if st.nc[0] > st.nc[st.outer]:
        st.outer = 0
    if st.forced_outer >= 0:
        st.outer = st.forced_outer
    for a in range(3):
        if a != st.outer:
            inner[k] = a
            k += 1
    st.cs[inner[0]] = 1
    st.cs[inner[1]] = st.nc[inner[0]]
    st.cs[st.outer] = st.nc[inner[0]] * st.nc[inner[1]]


cdef inline int cell_index(const State* st, int cx, int cy, int cz) noexcept nogil:
    return cx * st.cs[0] + cy * st.cs[1] + cz * st.cs[2]


cdef inline int cell_coord(const State* st, int c, int a) noexcept nogil:
    return (c // st.cs[a]) % st.nc[a]


cdef int build_grid(State* st, const double* ext) noexcept nogil:
    """Choose cells (edge >= contact distance + skin) and their image shifts.

    ext holds the particles' lower (0..2) and upper (3..5) extent per axis.
    """
    cdef int a, i, b, n = st.n
    cdef double mn, mx, want, cells = 1.0
    cdef double extent[3]
    cdef int total
    for a in range(3):
        if st.periodic[a]:
            st.clo[a] = st.lo[a]
            # counts are capped in double first: a huge box would overflow the int
            want = fmin(floor(st.L[a] / st.edge), st.max_cells)
            st.nc[a] = <int>want
            # multicolour needs an even count (or exactly 3, coloured mod 3)
            if st.nc[a] > 3 and st.nc[a] % 2 == 1:
                st.nc[a] -= 1
        else:
            mn = ext[a]; mx = ext[3 + a]
            if n == 0:
                mn = 0.0; mx = 0.0
            extent[a] = mx - mn
            st.clo[a] = mn
            want = fmin(floor(extent[a] / st.edge), st.max_cells)
            st.nc[a] = <int>want if want >= 1.0 else 1
        cells = cells * st.nc[a]
    # a far-flung particle on an open axis, or a periodic box much larger than the
    # spheres, must not blow up memory: widen the cells of the axis with the most
    while cells > st.max_cells:
        b = -1
        for a in range(3):
            if st.nc[a] > (3 if st.periodic[a] else 1) and (b < 0 or st.nc[a] > st.nc[b]):
                b = a
        if b < 0:
            break
        cells = cells / st.nc[b]
        if st.periodic[b]:
            st.nc[b] = st.nc[b] // 2
            if st.nc[b] > 3 and st.nc[b] % 2 == 1:
                st.nc[b] -= 1
            if st.nc[b] < 3:
                st.nc[b] = 3
        else:
            st.nc[b] = (st.nc[b] + 1) // 2
        cells = cells * st.nc[b]
    for a in range(3):
        if st.periodic[a]:
            st.cw[a] = st.L[a] / st.nc[a]
        else:
            st.cw[a] = extent[a] / st.nc[a] if extent[a] > 0 else st.edge
    total = st.nc[0] * st.nc[1] * st.nc[2]
    cell_order(st)
    if total + 1 > st.ccap:
        st.ccap = total + 1
        st.cell_start = <int*>grow(st.cell_start, st.ccap * sizeof(int), &st.err)
        st.cell_next = <int*>grow(st.cell_next, st.ccap * sizeof(int), &st.err)
        if st.err == E_NOMEM:
            return -1
    st.ncell = total
    for a in range(27):
        st.shift[3*a] = ((a // 9) - 1) * (st.L[0] if st.periodic[0] else 0.0)
        st.shift[3*a+1] = (((a // 3) % 3) - 1) * (st.L[1] if st.periodic[1] else 0.0)
        st.shift[3*a+2] = ((a % 3) - 1) * (st.L[2] if st.periodic[2] else 0.0)
    return 0


cdef inline void gather3(double* a, const int* perm, double* tmp, Py_ssize_t lo,
                         Py_ssize_t hi) noexcept nogil:
    cdef Py_ssize_t k
    for k in range(lo, hi):
        tmp[3*k] = a[3*perm[k]]
        tmp[3*k+1] = a[3*perm[k]+1]
        tmp[3*k+2] = a[3*perm[k]+2]


cdef void sort_worker(State* st, int tid, int nth) noexcept nogil:
    """One thread's share of binning and reordering.

    Phases are separated by barriers: wrap and extent, (thread 0) grid, cell index
    and per-thread counts, the counting sort's offsets and scatter, gather of every
    per-particle array by the new order.
    """
    cdef Py_ssize_t i, k, q, m, lo, hi, clo, chi
    cdef int a, c, cx, cy, cz, t, n = st.n
    cdef int* H
    cdef double w
    cdef double mn[3]
    cdef double mx[3]
    cdef double* ext = st.ext
    thread_range(n, tid, nth, &lo, &hi)
    for a in range(3):
        mn[a] = 1e300; mx[a] = -1e300
    # wrap periodic coordinates (only here, so list image codes stay valid between builds)
    for i in range(lo, hi):
        for a in range(3):
            if not fabs(st.x[3*i+a]) < 1e300:
                # a backstop: the drift's test keeps a step's move under the smallest
                # diameter (<= 2e75), which cannot carry a coordinate this far; a move
                # that far would trigger this rebuild.  Left out of the extent, so the
                # grid stays finite
                set_err(st, E_NONFINITE, <int>i, 1 + a, st.x[3*i+a])
            elif st.periodic[a]:
                # a run moves a sphere under a box length between builds (the list
                # test rebuilds within half a skin), so each build counts +-1 at most
                # (the counts stop at +-2**31 - 1 rather than overflow: 2**30 crossings
                # past the largest a state may hold)
                if st.x[3*i+a] < st.lo[a]:
                    st.x[3*i+a] += st.L[a]
                    if st.img[3*i+a] > -2147483647:
                        st.img[3*i+a] -= 1
                if st.x[3*i+a] >= st.hi[a]:
                    st.x[3*i+a] -= st.L[a]
                    if st.img[3*i+a] < 2147483647:
                        st.img[3*i+a] += 1
                if st.x[3*i+a] < st.lo[a] or st.x[3*i+a] >= st.hi[a]:
                    # more than a box length out (positions given so; ParticleSystem
                    # keeps them within 2**30 box lengths, so the count fits an int)
                    w = floor((st.x[3*i+a] - st.lo[a]) / st.L[a])
                    st.x[3*i+a] -= st.L[a] * w
                    # the Engine refuses coordinates beyond 2**30 box lengths; the
                    # clamp keeps the cast defined whatever comes
                    st.img[3*i+a] = <int>fmin(fmax(st.img[3*i+a] + w, -2147483647.0), 2147483647.0)
                    if st.x[3*i+a] >= st.hi[a] or st.x[3*i+a] < st.lo[a]:
                        st.x[3*i+a] = st.lo[a]
            else:
                if st.x[3*i+a] < mn[a]: mn[a] = st.x[3*i+a]
                if st.x[3*i+a] > mx[a]: mx[a] = st.x[3*i+a]
    for a in range(3):
        ext[6*tid + a] = mn[a]
        ext[6*tid + 3 + a] = mx[a]
    dp_barrier()
    if tid == 0:
        for t in range(1, nth):
            for a in range(3):
                if ext[6*t + a] < ext[a]: ext[a] = ext[6*t + a]
                if ext[6*t + 3 + a] > ext[3 + a]: ext[3 + a] = ext[6*t + 3 + a]
        if build_grid(st, ext) == 0 and <Py_ssize_t>nth * st.ncell > st.hist_cap:
            st.hist_cap = <Py_ssize_t>nth * st.ncell
            st.hist = <int*>grow(st.hist, st.hist_cap * sizeof(int), &st.err)
    dp_barrier()
    # only a failed allocation stops the sort: with another error pending (a particle
    # that crossed a wall this step) the list is still built, on this grid
    if st.err == E_NOMEM:
        return
    # stable counting sort, by the team: equal cells keep their current relative
    # order, as one thread would leave them (so the list, and the results, are the
    # same on any team).  Each thread counts its particles per cell ...
    H = st.hist + <Py_ssize_t>tid * st.ncell
    memset(H, 0, st.ncell * sizeof(int))
    for i in range(lo, hi):
        cx = <int>floor((st.x[3*i] - st.clo[0]) / st.cw[0])
        cy = <int>floor((st.x[3*i+1] - st.clo[1]) / st.cw[1])
        cz = <int>floor((st.x[3*i+2] - st.clo[2]) / st.cw[2])
        cx = 0 if cx < 0 else (st.nc[0] - 1 if cx >= st.nc[0] else cx)
        cy = 0 if cy < 0 else (st.nc[1] - 1 if cy >= st.nc[1] else cy)
        cz = 0 if cz < 0 else (st.nc[2] - 1 if cz >= st.nc[2] else cz)
        c = cell_index(st, cx, cy, cz)
        st.cell_of[i] = c
        H[c] += 1
    dp_barrier()
    # ... per cell (cells split by thread), the lower threads' counts become each
    # thread's start within the cell, and the cell's total is kept ...
    thread_range(st.ncell, tid, nth, &clo, &chi)
    m = 0
    for c in range(clo, chi):
        k = 0
        for t in range(nth):
            q = st.hist[<Py_ssize_t>t * st.ncell + c]
            st.hist[<Py_ssize_t>t * st.ncell + c] = <int>k
            k += q
        st.cell_next[c] = <int>k
        m += k
    st.tsum[tid] = m
    dp_barrier()
    # ... then the cells' starts (this thread's cells start after the lower threads'
    # particles), and each thread's slots ...
    m = 0
    for t in range(tid):
        m += st.tsum[t]
    for c in range(clo, chi):
        st.cell_start[c] = <int>m
        for t in range(nth):
            st.hist[<Py_ssize_t>t * st.ncell + c] += <int>m
        m += st.cell_next[c]
    if tid == nth - 1:
        st.cell_start[st.ncell] = n
    dp_barrier()
    # ... into which it puts its particles in order
    for i in range(lo, hi):
        c = st.cell_of[i]
        st.perm[H[c]] = <int>i
        H[c] += 1
    dp_barrier()
    # reorder so that neighbours are near in memory; ids keep the user's identity
    permute_range(st.x, st, lo, hi, 3)
    permute_range(st.v, st, lo, hi, 3)
    if st.friction:
        permute_range(st.om, st, lo, hi, 3)
    permute_range(st.rad, st, lo, hi, 1)
    permute_range(st.mass, st, lo, hi, 1)
    if st.has_fixed:
        permute_range(st.kmass, st, lo, hi, 1)
    if st.img != NULL:
        permute_ints3(st.img, st, lo, hi)
    for k in range(lo, hi):
        st.tmpi[k] = st.ids[st.perm[k]]
    dp_barrier()
    for k in range(lo, hi):
        st.ids[k] = st.tmpi[k]
    # cell of each sorted particle, from the cell ranges (cells split by thread)
    thread_range(st.ncell, tid, nth, &lo, &hi)
    for k in range(lo, hi):
        for i in range(st.cell_start[k], st.cell_start[k + 1]):
            st.cell_of[i] = <int>k


cdef inline void permute_range(double* a, State* st, Py_ssize_t lo, Py_ssize_t hi,
                               int w) noexcept nogil:
    """a[k] = a[perm[k]] for this thread's k, through the scratch array (two barriers)."""
    cdef Py_ssize_t k
    if w == 3:
        gather3(a, st.perm, st.tmp, lo, hi)
    else:
        for k in range(lo, hi):
            st.tmp[k] = a[st.perm[k]]
    dp_barrier()
    if hi > lo:
        memcpy(a + w * lo, st.tmp + w * lo, w * (hi - lo) * sizeof(double))
    dp_barrier()


cdef inline void permute_ints3(int* a, State* st, Py_ssize_t lo, Py_ssize_t hi) noexcept nogil:
    """permute_range for an (n, 3) int array, through the double scratch (which holds it)."""
    cdef Py_ssize_t k
    cdef int* tmp = <int*>st.tmp
    for k in range(lo, hi):
        tmp[3*k] = a[3*st.perm[k]]
        tmp[3*k+1] = a[3*st.perm[k]+1]
        tmp[3*k+2] = a[3*st.perm[k]+2]
    dp_barrier()
    if hi > lo:
        memcpy(a + 3 * lo, tmp + 3 * lo, 3 * (hi - lo) * sizeof(int))
    dp_barrier()


cdef void rebuild_team(State* st, int T, int tid, int nth) noexcept nogil:
    """One thread's share of a rebuild: wrap, bin, reorder by cell, half list, reference positions.

    Ends without a barrier; fatal errors are left in st.err.
    """
    cdef Py_ssize_t lo, hi
    sort_worker(st, tid, nth)
    dp_barrier()
    if st.err == E_NOMEM:
        return
    build_list_team(st, T, True, tid, nth)
    dp_barrier()
    if fatal(st.err):
        return
    thread_range(st.n, tid, nth, &lo, &hi)
    if hi > lo:
        memcpy(st.x0 + 3 * lo, st.x + 3 * lo, 3 * (hi - lo) * sizeof(double))
    if tid == 0:
        st.list_version += 1
        st.nbuild += 1
        st.stale = 0


cdef int rebuild(State* st, int T) noexcept nogil:
    """Wrap, bin by counting sort, reorder every per-particle array by cell, build the half list."""
    cdef int tid, nth
    if team_prepare(st, T) < 0:
        return -1
    with parallel(num_threads=team_size(T)):
        tid = omp_get_thread_num()
        nth = omp_get_num_threads()
        rebuild_team(st, T, tid, nth)
    return -1 if fatal(st.err) else 0


cdef int build_full(State* st, int T) noexcept nogil:
    if st.full_version == st.list_version:
        return 0
    if build_list(st, T, False) < 0:
        return -1
    st.full_version = st.list_version
    return 0


cdef inline bint moved_far(const double* x, const double* x0, double lim) noexcept nogil:
    """Whether a particle moved more than half the skin (lim = skin^2 / 4) since the last build."""
    cdef double dx = x[0] - x0[0], dy = x[1] - x0[1], dz = x[2] - x0[2]
    return dx*dx + dy*dy + dz*dz > lim


cdef void moved_worker(State* st, int tid, int nth) noexcept nogil:
    """What kick_drift leaves for forces_team, without moving anything: moved[tid],
    whether a particle of this thread moved more than half the skin, and its forces
    (and torques) zeroed."""
    cdef Py_ssize_t i, lo, hi
    cdef int moved = 0
    cdef double lim = 0.25 * st.skin * st.skin
    thread_range(st.n, tid, nth, &lo, &hi)
    if hi > lo:
        memset(st.f + 3 * lo, 0, 3 * (hi - lo) * sizeof(double))
        if st.friction:
            memset(st.tq + 3 * lo, 0, 3 * (hi - lo) * sizeof(double))
    for i in range(lo, hi):
        moved |= moved_far(st.x + 3 * i, st.x0 + 3 * i, lim)
    st.moved[tid] = moved


# ---------------------------------------------------------------- thread plans

cdef int plan_start(State* st, int method, int T) noexcept nogil:
    """Chunks, flags, transposed cross lists or bands for method on T chunks.

    Returns -1 on error, 0 when the plan is ready, 1 when multicolour's sweep is
    still to be built (colour_plan_team or plan's serial steps, then colour_finish),
    2 when private's bands are (private_band for every chunk).
    """
    cdef int n = st.n, i, j, t, k
    cdef Py_ssize_t e, total
    cdef double w
    cdef int colours[3]
    cdef int* wt
    if st.pT != T:
        st.pT = T
        for k in range(8):
            st.plan_version[k] = -1
        st.pc = <int*>grow(st.pc, (T + 1) * sizeof(int), &st.err)
        st.fc = <int*>grow(st.fc, (T + 1) * sizeof(int), &st.err)
        st.band = <int*>grow(st.band, 4 * T * sizeof(int), &st.err)
        if st.err == E_NOMEM:
            return -1
    if st.plan_version[method] == st.list_version:
        return 0
    # an entry costs its distance test, a touching one also the contact law and
    # its writes, about twice as much (callgrind: ~46 and ~90 instructions); rows
    # cost nothing apart (the walk runs over flat entry ranges)
    if method == FULL:
        if build_full(st, T) < 0:
            return -1
        balanced_chunks(st.foff, 1, st.ftouch, 2.0, n, T, st.fc)
        st.plan_version[method] = st.list_version
        return 0
    balanced_chunks(st.seg, 8, st.touch, 2.0, n, T, st.pc)
    if method == BOUNDARY:
        # flag particles that receive writes from more than one chunk
        memset(st.flag, 0, n)
        for t in range(T):
            for i in range(st.pc[t], st.pc[t + 1]):
                for e in range(st.seg[8*i], st.seg[8*i + 8]):
                    j = st.hent[e] >> 5
                    if j >= st.pc[t + 1]:
                        st.flag[j] = 1
    elif method == HYBRID:
        # transposed list of cross-chunk pairs: (i, j) with j in a later chunk -> row j
        memset(st.roff, 0, (n + 1) * sizeof(int))
        for t in range(T):
            for i in range(st.pc[t], st.pc[t + 1]):
                for e in range(st.seg[8*i], st.seg[8*i + 8]):
                    j = st.hent[e] >> 5
                    if j >= st.pc[t + 1]:
                        st.roff[j + 1] += 1
        for i in range(n):
            st.roff[i + 1] += st.roff[i]
        total = st.roff[n]
        if total > st.rcap:
            st.rcap = total + total // 2 + 64
            st.rent = <entry_t*>grow(st.rent, st.rcap * sizeof(entry_t), &st.err)
            st.rrow = <int*>grow(st.rrow, st.rcap * sizeof(int), &st.err)
            if st.err == E_NOMEM:
                return -1
        # fill in row order of i so each reverse row is in a fixed order
        for t in range(T):
            for i in range(st.pc[t], st.pc[t + 1]):
                for e in range(st.seg[8*i], st.seg[8*i + 8]):
                    j = st.hent[e] >> 5
                    if j >= st.pc[t + 1]:
                        st.rent[st.roff[j]] = (<entry_t>i << 5) | (26 - (st.hent[e] & 31))
                        st.rrow[st.roff[j]] = j
                        st.roff[j] += 1
        for i in range(n, 0, -1):
            st.roff[i] = st.roff[i - 1]
        st.roff[0] = 0
    elif method == PRIVATE:
        if T > 1 and <Py_ssize_t>T * 3 * n > st.pcap:
            st.pcap = <Py_ssize_t>T * 3 * n
            st.pbuf = <double*>grow(st.pbuf, st.pcap * sizeof(double), &st.err)
            if st.friction:
                st.ptq = <double*>grow(st.ptq, st.pcap * sizeof(double), &st.err)
            if st.err == E_NOMEM:
                return -1
        return 2
    elif method == COLOUR:
        return -1 if colour_prepare(st, T) < 0 else 1
    st.plan_version[method] = st.list_version
    return 0


cdef void private_band(State* st, int t) noexcept nogil:
    """Chunk t's bands: it writes its own rows pc[t]..pc[t+1] directly (no other
    chunk writes them before the reduction) and its partners beyond into its
    buffer, rows band[4t]..band[4t+1] and band[4t+2]..band[4t+3].

    The partners of a chunk's rows lie in the next cell layer of the outermost
    axis (cell_order): one band.  Where it is periodic, the rows of layer 0 also pair with
    the last layer through the wrap, at the far end of the rows; one band up to
    there would make the first chunk zero and reduce all rows between, about
    (T-1)/T of them, every step.  So the partners in the last layer form a second
    band unless they adjoin the first.
    """
    cdef Py_ssize_t e
    cdef int j, own = st.pc[t + 1], end = st.pc[t + 1]
    cdef int top = st.n, lo2 = st.n, hi2 = 0
    cdef int layer = st.ncell // st.nc[st.outer]
    if st.periodic[st.outer] and st.nc[st.outer] >= 3:
        top = st.cell_start[st.ncell - layer]
    if top < own:
        top = own
    for e in range(st.seg[8 * st.pc[t]], st.seg[8 * st.pc[t + 1]]):
        j = st.hent[e] >> 5
        if j < own:
            continue
        if j < top:
            if j + 1 > end:
                end = j + 1
        else:
            if j < lo2:
                lo2 = j
            if j + 1 > hi2:
                hi2 = j + 1
    if hi2 > 0 and lo2 <= end:
        # the two bands touch: one band
        end = hi2 if hi2 > end else end
        hi2 = 0
    if hi2 == 0:
        lo2 = end
        hi2 = end
    st.band[4 * t] = own
    st.band[4 * t + 1] = end
    st.band[4 * t + 2] = lo2
    st.band[4 * t + 3] = hi2


cdef void plan_finish(State* st, int method, int T, int r, int tid, int nth) noexcept nogil:
    """Thread tid's share (of nth) of what plan_start left (its result r: 1 or 2).

    The O(entries) part of a plan; thread 0 then marks the plan current.  The
    caller puts a barrier after it before the plan is used.
    """
    cdef int t
    if r == 1:
        colour_plan_team(st, T, tid, nth)
        if tid == 0:
            colour_finish(st, T)
    elif r == 2:
        t = tid
        while t < T:
            private_band(st, t)
            t = t + nth
    if tid == 0:
        st.plan_version[method] = st.list_version


cdef int plan(State* st, int method, int T) noexcept nogil:
    """The whole plan of method on T chunks, by the calling thread alone."""
    cdef int r = plan_start(st, method, T)
    if r > 0:
        plan_finish(st, method, T, r, 0, 1)
        r = 0
    return r


cdef int colour_prepare(State* st, int T) noexcept nogil:
    """Colour plan, serial head: storage, and the blocks sorted by colour (O(cells))."""
    cdef int a, c, k, col
    cdef int nca[3]
    for a in range(3):
        nca[a] = 3 if (st.periodic[a] and st.nc[a] == 3) else (1 if st.nc[a] == 1 else 2)
    st.ncol = nca[0] * nca[1] * nca[2]
    if st.ncell + 1 > st.bcap:
        st.bcap = st.ncell + 1
        st.blk = <int*>grow(st.blk, st.bcap * sizeof(int), &st.err)
        st.bstart = <int*>grow(st.bstart, st.bcap * sizeof(int), &st.err)
        st.bw = <Py_ssize_t*>grow(st.bw, st.bcap * sizeof(Py_ssize_t), &st.err)
    st.coff = <int*>grow(st.coff, (st.ncol + 1) * sizeof(int), &st.err)
    st.cchunk = <int*>grow(st.cchunk, st.ncol * (PIECES * T + 1) * sizeof(int), &st.err)
    st.ctake = <int*>grow(st.ctake, 16 * st.ncol * T * sizeof(int), &st.err)
    if st.seg[8 * st.n] + 1 > st.mcap:
        st.mcap = st.seg[8 * st.n] + st.seg[8 * st.n] // 2 + 64
        st.mrow = <int*>grow(st.mrow, st.mcap * sizeof(int), &st.err)
        st.ment = <entry_t*>grow(st.ment, st.mcap * sizeof(entry_t), &st.err)
    if st.err == E_NOMEM:
        return -1
    memset(st.ctake, 0, 16 * st.ncol * T * sizeof(int))
    memset(st.coff, 0, (st.ncol + 1) * sizeof(int))
    for c in range(st.ncell):
        st.coff[block_colour(st, c, nca) + 1] += 1
    for k in range(st.ncol):
        st.coff[k + 1] += st.coff[k]
    memcpy(st.cell_next, st.coff, st.ncol * sizeof(int))
    for c in range(st.ncell):
        col = block_colour(st, c, nca)
        st.blk[st.cell_next[col]] = c
        st.cell_next[col] += 1
    return 0


cdef void colour_offsets(State* st) noexcept nogil:
    """Block counts to offsets in the colour sweep (serial, O(cells))."""
    cdef int idx
    st.bstart[0] = 0
    for idx in range(st.ncell):
        st.bstart[idx + 1] += st.bstart[idx]


# what colour_sweep does with the blocks it visits
cdef enum:
    SWEEP_COUNT = 0   # only count each block's entries, into bstart[idx + 1]
    SWEEP_FILL = 1    # fill the sweep at the offsets in bstart, weights into bw[idx + 1]
    SWEEP_SERIAL = 2  # one thread: fill all blocks and set bstart as it goes


cdef void colour_sweep(State* st, int idx0, int idx1, int mode) noexcept nogil:
    """Blocks idx0..idx1 of the sorted blocks: their entry counts, or their sweep.

    The sweep holds each block's half-list segments, and each block's weight goes
    into bw[idx + 1].  Each (i, o) segment of the half list belongs to one block,
    so blocks fill disjoint ranges (from bstart) and any thread may fill any of
    them.
    """
    cdef int idx, o, q, i
    cdef int cells[8]
    cdef Py_ssize_t e, m, w
    cdef double dx, dy, dz, rs, ri
    cdef entry_t qe
    cdef const double* sh
    cdef const double* xi
    cdef const double* xj
    cdef const double* x = st.x
    cdef const double* rad = st.rad
    cdef const double* shift = st.shift
    cdef const int* seg = st.seg
    cdef const entry_t* hent = st.hent
    cdef int* mrow = st.mrow
    cdef entry_t* ment = st.ment
    m = st.bstart[idx0] if mode == SWEEP_FILL else 0
    for idx in range(idx0, idx1):
        if mode == SWEEP_SERIAL:
            st.bstart[idx] = <int>m
        w = 0
        block_cells(st, st.blk[idx], cells)
        for o in range(8):
            q = cells[o]
            if q < 0:
                continue
            for i in range(st.cell_start[q], st.cell_start[q + 1]):
                if mode == SWEEP_COUNT:
                    w += seg[8*i + o + 1] - seg[8*i + o]
                    continue
                xi = x + 3 * i
                ri = rad[i]
                for e in range(seg[8*i + o], seg[8*i + o + 1]):
                    qe = hent[e]
                    mrow[m] = i
                    ment[m] = qe
                    m += 1
                    # touching at the build, by the pair loop's test
                    xj = x + 3 * (qe >> 5)
                    sh = shift + 3 * (qe & 31)
                    dx = xi[0] - xj[0] - sh[0]
                    dy = xi[1] - xj[1] - sh[1]
                    dz = xi[2] - xj[2] - sh[2]
                    rs = ri + rad[qe >> 5]
                    w += 1 + 2 * (dx*dx + dy*dy + dz*dz < rs * rs)
        if mode == SWEEP_COUNT:
            st.bstart[idx + 1] = <int>w
        else:
            st.bw[idx + 1] = w
    if mode == SWEEP_SERIAL:
        st.bstart[st.ncell] = <int>m


cdef void colour_finish(State* st, int T) noexcept nogil:
    """Colour plan, serial tail: weights to prefix sums, then PIECES * T pieces per colour.

    Pieces are balanced as the row chunks are, a touching entry weighing three
    (it also runs the contact law and its writes): the lower layers of a settled
    bed touch more, and chunks balanced by entry count alone left the thread below
    waiting ~5% of each colour.
    """
    cdef int k, idx, t, npc = PIECES * T
    cdef int* cut
    cdef Py_ssize_t total, base
    cdef const int* bstart = st.bstart
    cdef Py_ssize_t* bw = st.bw
    bw[0] = 0
    for idx in range(st.ncell):
        bw[idx + 1] += bw[idx]
    for k in range(st.ncol):
        # cut only between blocks, at the block that reaches the end of the next piece
        cut = st.cchunk + k * (npc + 1)
        base = bw[st.coff[k]]
        total = bw[st.coff[k + 1]] - base
        t = 1
        cut[0] = bstart[st.coff[k]]
        for idx in range(st.coff[k], st.coff[k + 1]):
            # piece t - 1 ends at this share of the colour
            while t < npc and (bw[idx + 1] - base) * T >= total * (
                    (t - 1) // PIECES + PIECE_END[(t - 1) % PIECES]):
                cut[t] = bstart[idx + 1]
                t += 1
        while t <= npc:
            cut[t] = bstart[st.coff[k + 1]]
            t += 1


cdef inline int entry_block(const State* st, Py_ssize_t m) noexcept nogil:
    """The first block whose sweep starts at or after entry m (bstart is sorted)."""
    cdef int lo = 0, hi = st.ncell, mid
    while lo < hi:
        mid = (lo + hi) // 2
        if st.bstart[mid] < m:
            lo = mid + 1
        else:
            hi = mid
    return lo


cdef void colour_plan_team(State* st, int T, int tid, int nth) noexcept nogil:
    """The colour sweep's count and fill, shared by the team, after colour_prepare.

    Thread 0 does the serial O(cells) steps between barriers; the O(entries)
    work (a distance test per entry, 7-9 ms per plan at large) is split by
    blocks: counts by block index, the fill by entries.  One thread fills alone
    without the counting pass.  Ends with a barrier (none for one thread).  The
    plan does not depend on the split, so neither do the results.
    """
    cdef Py_ssize_t lo, hi
    if nth == 1:
        colour_sweep(st, 0, st.ncell, SWEEP_SERIAL)
        return
    thread_range(st.ncell, tid, nth, &lo, &hi)
    colour_sweep(st, <int>lo, <int>hi, SWEEP_COUNT)
    dp_barrier()
    if tid == 0:
        colour_offsets(st)
    dp_barrier()
    thread_range(st.bstart[st.ncell], tid, nth, &lo, &hi)
    # the last thread also takes the empty blocks at the end (their weight is 0)
    colour_sweep(st, entry_block(st, lo), st.ncell if tid == nth - 1 else entry_block(st, hi),
                 SWEEP_FILL)
    dp_barrier()


cdef inline int block_colour(const State* st, int c, const int* nca) noexcept nogil:
    cdef int cx = cell_coord(st, c, 0)
    cdef int cy = cell_coord(st, c, 1)
    cdef int cz = cell_coord(st, c, 2)
    return (cx % nca[0]) + nca[0] * ((cy % nca[1]) + nca[1] * (cz % nca[2]))


# ---------------------------------------------------------------- driver

cdef int forces_team(model_t* tag, State* st, int method, int T, int tid, int nth,
                     bint kick) noexcept nogil:
    """One thread's share of a step after the drift: rebuild if a particle moved far, the
    method's plan, pair forces, walls and gravity, and (kick) the final half kick.

    Call it past a barrier, with moved[] set for every thread.  Thread 0 does the
    serial decisions between barriers; every thread returns the same code: 0 go
    on, 1 stopped before the forces (lists unusable), 2 forces done but an error
    was raised.  Ends with a barrier.
    """
    cdef int t
    cdef bint rebuild_now = False, current
    cdef double t1 = 0.0, t2 = 0.0, tk
    # every thread reads the same flags (written before the caller's barrier) and the
    # same list and plan versions (changed only past the barrier below), so the team
    # agrees without a barrier on whether this step needs a rebuild or a new plan
    for t in range(nth):
        rebuild_now |= st.moved[t]
    rebuild_now |= st.stale
    current = (not rebuild_now and st.pT == T and st.plan_version[method] == st.list_version
               and (method != FULL or st.full_version == st.list_version))
    if tid == 0:
        t1 = dp_now()
        st.threads_used = nth
    if not current:
        # thread 0 changes the lists and plans only past this barrier, once every
        # thread has read them for its `current`
        dp_barrier()
        if rebuild_now:
            rebuild_team(st, T, tid, nth)
            dp_barrier()
        if method == FULL and not fatal(st.err) and st.full_version != st.list_version:
            build_list_team(st, T, False, tid, nth)
            dp_barrier()
            if tid == 0:
                st.full_version = st.list_version
        if tid == 0:
            st.pfill = 0
            if fatal(st.err):
                st.halt = 1
            else:
                st.pfill = plan_start(st, method, T)
                st.halt = 1 if st.pfill < 0 else 0
        dp_barrier()
        if st.halt:
            return 1
        if st.pfill > 0:
            # the O(entries) part of the plan by the whole team
            plan_finish(st, method, T, st.pfill, tid, nth)
            dp_barrier()
    if tid == 0:
        t2 = dp_now()
        st.t_neigh += t2 - t1
    pair_worker(tag, st, method, T, tid, nth)
    dp_barrier()
    t1 = dp_now()
    if tid == 0:
        st.t_force += t1 - t2
    external_kick(tag, st, tid, nth, kick)
    tk = dp_now() - t1
    st.itime[8 * tid] += tk
    st.tbusy[8 * tid + 1] += tk
    dp_barrier()
    if tid == 0:
        st.t_integrate += dp_now() - t1
        st.halt = 2 if st.err != E_NONE else 0
    dp_barrier()
    return st.halt


cdef void step_team(model_t* tag, State* st, int nsteps, int method, int T, int tid,
                    int nth) noexcept nogil:
    """One thread's share of nsteps velocity-Verlet steps, in LAMMPS order.

    The whole call runs in one thread team: phases are separated by barriers
    instead of starting a parallel region each (three per step before).  Stops
    after the step that raised an error.
    """
    cdef int s, r
    cdef double t0 = 0.0, t1
    for s in range(nsteps):
        t0 = dp_now()
        kick_drift(tag, st, tid, nth)
        t1 = dp_now() - t0
        st.itime[8 * tid] += t1
        st.tbusy[8 * tid + 1] += t1
        dp_barrier()
        if tid == 0:
            st.t_integrate += dp_now() - t0
            balance_step(st, nth)
        r = forces_team(tag, st, method, T, tid, nth, True)
        if tid == 0 and r != 1:
            st.steps_done = s + 1
        if r:
            break


cdef int run_steps(model_t* tag, State* st, int nsteps, int method, int T,
                   int* done) noexcept nogil:
    """Velocity-Verlet steps in LAMMPS order; stops after the step that raised an error."""
    cdef int tid, nth
    done[0] = 0
    if nsteps <= 0:
        return 0
    if team_prepare(st, T) < 0:
        return -1
    st.steps_done = 0
    with parallel(num_threads=team_size(T)):
        tid = omp_get_thread_num()
        nth = omp_get_num_threads()
        step_team(tag, st, nsteps, method, T, tid, nth)
    done[0] = st.steps_done
    return -1 if st.err != E_NONE else 0


cdef void forces_now(model_t* tag, State* st, int method, int T) noexcept nogil:
    """Forces of the current state: rebuild the list if needed, then as in a step, without kick."""
    cdef int tid, nth
    if team_prepare(st, T) < 0:
        return
    with parallel(num_threads=team_size(T)):
        tid = omp_get_thread_num()
        nth = omp_get_num_threads()
        moved_worker(st, tid, nth)
        dp_barrier()
        forces_team(tag, st, method, T, tid, nth, False)


cdef inline void tally(Recorder* r, int64_t* work, Py_ssize_t slot, Py_ssize_t slots) noexcept nogil:
    """Add the recorder's counts since the last tally to slot of work[3, slots] (if given)."""
    if work != NULL:
        work[slot] += r.entries
        work[slots + slot] += r.touching
        work[2 * slots + slot] += r.locked
    r.entries = 0
    r.touching = 0
    r.locked = 0


cdef void replay(State* st, int method, int T, Recorder* r, int64_t* work) noexcept nogil:
    """Run method's chunk loops for T chunks, in chunk order, into the recorder.

    The schedule tools' one copy of how a force evaluation splits into chunks.
    work (or NULL): counts of shape (3, phases, T), phase-major, by chunk; a
    multicolour piece counts for the chunk that owns it (piece // PIECES).
    Private's reduction is recorded as phase 1 and walks no entries.
    """
    cdef Frictionless* tag = NULL
    cdef int ch, k
    cdef Py_ssize_t slots
    r.n = st.n
    r.lo = 0
    r.hi = st.n
    if plan(st, method, T) != 0:
        return
    if method == COLOUR:
        slots = <Py_ssize_t>st.ncol * T
        # pieces, not chunks: any thread may run any piece of a colour
        for k in range(st.ncol):
            r.cur_phase = k
            for ch in range(PIECES * T):
                r.cur_chunk = ch
                colour_piece(tag, r, st, k, ch, T)
                tally(r, work, k * T + ch // PIECES, slots)
        return
    for ch in range(T):
        r.cur_chunk = ch
        if method == PRIVATE:
            r.buf = 1 + ch
            r.lo = st.pc[ch]
            r.hi = st.pc[ch + 1]
        chunk_work(tag, r, st, method, ch, T)
        tally(r, work, ch, T)
    r.lo = 0
    r.hi = st.n
    if method == PRIVATE and T > 1:
        r.cur_phase = 1
        r.buf = 0
        for ch in range(T):
            r.cur_chunk = ch
            reduce_private(tag, r, st, st.pc[ch], st.pc[ch + 1], T)


def _int_arg(name, value):
    """value as a Python int; the C int arguments took 2.5 as 2 and True as 1."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    return int(value)


cdef inline double wall_gap(const State* s, Py_ssize_t i, int a) noexcept nogil:
    """Particle i's centre from the nearer wall of walled axis a, along the wall's
    normal into the box: + from lo, - from hi (the serial queries'; a sphere touches
    it when gap^2 <= r^2, overlapping by r - |gap|)."""
    cdef double del1 = s.x[3*i+a] - s.lo[a] if s.has_lo[a] else 1e300
    cdef double del2 = s.hi[a] - s.x[3*i+a] if s.has_hi[a] else 1e300
    return del1 if del1 < del2 else -del2


cdef inline double spring_energy(const State* s, double ov, double reff) noexcept nogil:
    """A contact's normal spring energy over kn / 2, at overlap ov: ov^2, or with Hertz
    (F = kn sqrt(R_eff) ov^(3/2), energy (2/5) kn sqrt(R_eff) ov^(5/2)) 0.8 sqrt(R_eff) ov^(5/2)."""
    if s.hertz:
        return 0.8 * sqrt(reff * ov) * ov * ov
    return ov * ov


cdef inline double entry_branch(const State* s, int i, Py_ssize_t e, int* j,
                                double* br) noexcept nogil:
    """Half-list entry e of row i: its row j, the branch vector x_i - x_j across the
    entry's image shift in br[0:3], and the squared distance (the serial queries')."""
    cdef entry_t code = s.hent[e] & 31
    j[0] = s.hent[e] >> 5
    br[0] = s.x[3*i] - s.x[3*j[0]] - s.shift[3*code]
    br[1] = s.x[3*i+1] - s.x[3*j[0]+1] - s.shift[3*code+1]
    br[2] = s.x[3*i+2] - s.x[3*j[0]+2] - s.shift[3*code+2]
    return br[0]*br[0] + br[1]*br[1] + br[2]*br[2]


def _check_model(kn, gamma_n, friction, gamma_t, skin, gravity, dt) -> None:
    """The kernels' invariants on the contact law, skin, gravity and time step."""
    for name, val in (("kn", kn), ("gamma_n", gamma_n), ("friction", friction),
                      ("gamma_t", gamma_t), ("skin", skin)):
        if not (0.0 <= val < INFINITY):
            raise ValueError(f"Engine: {name} must be finite and >= 0, got {val!r}")
    if not (0.0 < dt < INFINITY) or len(gravity) != 3 or not all(np.isfinite(gravity)):
        raise ValueError(f"Engine: dt must be finite and > 0 (got {dt!r}), gravity 3 finite numbers")


def _within(a) -> bool:
    """Whether every value is finite and within +-1e300, the bound beyond which the
    kernels take a velocity or position as lost (a NaN is outside too)."""
    return bool((np.abs(np.asarray(a)) < 1e300).all())


def _fixed_arg(fixed, n):
    """The Engine's ``fixed``: an (n,) bool array, or None for none (None or all False)."""
    if fixed is None:
        return None
    fixed = np.asarray(fixed)
    if fixed.dtype != np.bool_ or fixed.shape != (n,):
        raise ValueError(f"Engine: fixed must be a boolean array of shape ({n},)")
    return fixed if fixed.any() else None


def _check_reach(x, periodic, lo, L) -> None:
    """Refuse a coordinate more than 2**30 box lengths from a periodic axis's box: its
    crossing count (an int) would not hold it."""
    xa = np.asarray(x)
    for a in range(3):
        if periodic[a] and xa.shape[0] and (np.abs(xa[:, a] - lo[a]) > 2.0**30 * L[a]).any():
            raise ValueError(f"Engine: a coordinate on periodic axis {a} is more than 2**30 box "
                             "lengths from the box")


cdef class Engine:
    """Owner of the compiled state; use it through :class:`dempar.ParticleSystem`.

    All arrays are kept internally in cell-sorted order and are copied in and out in
    the caller's order (``ids`` maps internal rows to caller rows).
    """
    cdef State st
    # set while a call runs without the GIL: another Python thread must not touch st
    cdef int busy
    # steps done by run() since construction (or as set): counted here, where no
    # KeyboardInterrupt can fall between a run's return and the count
    cdef readonly long long steps_total
    # set once __init__ has built the state: Engine.__new__(Engine) gives an engine
    # whose arrays are NULL, and a second __init__ would leak and mix two states
    cdef bint ready

    def __cinit__(self):
        memset(&self.st, 0, sizeof(State))
        self.st.pT = -1
        self.st.forced_outer = -1

    def __dealloc__(self):
        cdef State* s = &self.st
        cdef int t
        for t in range(s.nbuf):
            free(s.bufs[t].p)
            free(s.bufs[t].cd)
            free(s.bufs[t].ci)
            free(s.bufs[t].co)
        free(s.bufs)
        cdef object p
        for p in (<size_t>s.x, <size_t>s.v, <size_t>s.f, <size_t>s.om, <size_t>s.tq,
                  <size_t>s.x0, <size_t>s.rad, <size_t>s.mass, <size_t>s.ids, <size_t>s.img,
                  <size_t>s.cell_start, <size_t>s.cell_next, <size_t>s.hist, <size_t>s.tsum, <size_t>s.cell_of,
                  <size_t>s.perm, <size_t>s.tmp, <size_t>s.tmpi, <size_t>s.seg, <size_t>s.touch, <size_t>s.ftouch,
                  <size_t>s.hent, <size_t>s.foff, <size_t>s.fent, <size_t>s.pc,
                  <size_t>s.fc, <size_t>s.flag, <size_t>s.roff, <size_t>s.rent,
                  <size_t>s.band, <size_t>s.pbuf, <size_t>s.ptq, <size_t>s.blk, <size_t>s.bstart, <size_t>s.bw,
                  <size_t>s.coff, <size_t>s.cchunk, <size_t>s.ctake, <size_t>s.mrow, <size_t>s.ext,
                  <size_t>s.hrow, <size_t>s.frow, <size_t>s.rrow, <size_t>s.ment,
                  <size_t>s.lchunk):
            free(<void*><size_t>p)
        if s.has_fixed:
            free(s.kmass)      # else it is s.mass

    def __init__(self, double[:, ::1] x, double[:, ::1] v, double[::1] radius,
                 double[::1] mass, omega, periodic, has_lo, has_hi, lo, hi,
                 double kn, double gamma_n, double friction, double gamma_t,
                 gravity, double dt, double skin, fixed=None, bint hertz=False):
        cdef State* s = &self.st
        cdef int n = x.shape[0], a, i
        cdef double edge
        if self.ready:
            raise RuntimeError("Engine: already built; make a new one (or use ParticleSystem)")
        # the kernels' invariants; ParticleSystem checks them first, with its own messages
        periodic, has_lo, has_hi, lo, hi, gravity = (
            tuple(q) for q in (periodic, has_lo, has_hi, lo, hi, gravity))
        if (x.shape[1] != 3 or v.shape[0] != n or v.shape[1] != 3 or radius.shape[0] != n
                or mass.shape[0] != n
                or any(len(q) != 3 for q in (periodic, has_lo, has_hi, lo, hi, gravity))):
            raise ValueError("Engine: x, v must be (n, 3), radius and mass (n,); periodic, "
                             "has_lo, has_hi, lo, hi and gravity 3 long")
        if not (_within(x) and _within(v)):
            raise ValueError("Engine: positions and velocities must be finite, within +-1e300")
        _check_reach(x, [bool(p) for p in periodic], [float(q) for q in lo],
                     [float(hi[a]) - float(lo[a]) for a in range(3)])
        if not ((np.asarray(radius) > 0).all() and (np.asarray(mass) > 0).all()
                and np.isfinite(radius).all() and np.isfinite(mass).all()):
            raise ValueError("Engine: radii and masses must be finite and > 0")
        _check_model(kn, gamma_n, friction, gamma_t, skin, gravity, dt)
        edge = 2.0 * (float(np.max(radius)) if n else 0.0) + skin
        for a in range(3):
            if not (np.isfinite(lo[a]) and np.isfinite(hi[a])):
                raise ValueError(f"Engine: axis {a}: lo and hi must be finite")
            if periodic[a] and not hi[a] - lo[a] >= 3.0 * edge:
                raise ValueError(f"Engine: periodic axis {a} is {hi[a] - lo[a]!r} long, under 3 cells of {edge!r}")
            if has_lo[a] and has_hi[a] and not hi[a] > lo[a]:
                raise ValueError(f"Engine: axis {a}: walls need hi > lo")
        fixed = _fixed_arg(fixed, n)
        self._refuse_moving_fixed("velocities", v, fixed)
        if omega is not None:
            self._refuse_moving_fixed("angular velocities", omega, fixed)
        if friction > 0.0 and (omega is None or np.shape(omega) != (n, 3)
                               or not _within(omega)):
            raise ValueError("Engine: a frictional system needs finite angular velocities, (n, 3)")
        cdef double[:, ::1] om
        cdef Py_ssize_t m
        s.n = n
        s.friction = friction > 0.0
        s.kn = kn; s.gn = gamma_n; s.xmu = friction; s.gt = gamma_t; s.dt = dt
        s.hertz = hertz
        s.skin = skin
        for a in range(3):
            s.periodic[a] = bool(periodic[a])
            s.has_lo[a] = bool(has_lo[a])
            s.has_hi[a] = bool(has_hi[a])
            s.lo[a] = lo[a]
            s.hi[a] = hi[a]
            s.L[a] = hi[a] - lo[a] if s.periodic[a] else 0.0
            s.grav[a] = gravity[a]
        s.nwall = 0
        for a in range(3):
            if s.has_lo[a] or s.has_hi[a]:
                s.wall_axis[s.nwall] = a
                s.nwall += 1
        s.edge = edge
        s.dmin = 2.0 * float(np.min(radius)) if n else INFINITY
        s.max_cells = 8.0 * n + 4096
        m = max(n, 1)
        s.x = <double*>malloc(3 * m * sizeof(double))
        s.v = <double*>malloc(3 * m * sizeof(double))
        s.f = <double*>malloc(3 * m * sizeof(double))
        s.x0 = <double*>malloc(3 * m * sizeof(double))
        s.tmp = <double*>malloc(3 * m * sizeof(double))
        s.rad = <double*>malloc(m * sizeof(double))
        s.mass = <double*>malloc(m * sizeof(double))
        s.ids = <int64_t*>malloc(m * sizeof(int64_t))
        s.tmpi = <int64_t*>malloc(m * sizeof(int64_t))
        s.cell_of = <int*>malloc(m * sizeof(int))
        s.perm = <int*>malloc(m * sizeof(int))
        s.seg = <int*>malloc((8 * m + 1) * sizeof(int))
        s.touch = <int*>malloc((m + 1) * sizeof(int))
        s.ftouch = <int*>malloc((m + 1) * sizeof(int))
        s.foff = <int*>malloc((m + 1) * sizeof(int))
        s.roff = <int*>malloc((m + 1) * sizeof(int))
        s.flag = <unsigned char*>malloc(m)
        if s.friction:
            s.om = <double*>malloc(3 * m * sizeof(double))
            s.tq = <double*>malloc(3 * m * sizeof(double))
        cdef bint wraps = s.periodic[0] or s.periodic[1] or s.periodic[2]
        if wraps:
            s.img = <int*>calloc(3 * m, sizeof(int))
        if (s.x == NULL or s.v == NULL or s.f == NULL or s.x0 == NULL or s.tmp == NULL
                or s.rad == NULL or s.mass == NULL or s.ids == NULL or s.tmpi == NULL
                or s.cell_of == NULL or s.perm == NULL or s.seg == NULL or s.touch == NULL or s.ftouch == NULL or s.foff == NULL
                or s.roff == NULL or s.flag == NULL or (s.friction and (s.om == NULL or s.tq == NULL))
                or (wraps and s.img == NULL)):
            raise MemoryError(f"cannot allocate the state of {n} particles")
        if n:
            memcpy(s.x, &x[0, 0], 3 * n * sizeof(double))
            memcpy(s.v, &v[0, 0], 3 * n * sizeof(double))
            memcpy(s.rad, &radius[0], n * sizeof(double))
            memcpy(s.mass, &mass[0], n * sizeof(double))
            memset(s.f, 0, 3 * n * sizeof(double))
            # the same expression as the general m_eff, so results are bitwise the same
            s.meff0 = mass[0] * mass[0] / (mass[0] + mass[0])
        s.kmass = s.mass
        for i in range(n):
            s.ids[i] = i
        self._hold(fixed)
        if s.friction:
            om = omega
            if om.shape[0] != n or om.shape[1] != 3:
                raise ValueError("Engine: omega must be (n, 3)")
            if n:
                memcpy(s.om, &om[0, 0], 3 * n * sizeof(double))
                memset(s.tq, 0, 3 * n * sizeof(double))
        s.full_version = -1
        with nogil:
            rebuild(s, 1)
        self.ready = True
        self._check_error()

    # ------------------------------------------------------------ internals

    cdef int _enter(self, bint hold=False, int method=CRITICAL, int threads=1) except -1:
        """Refuse a call while another thread's call runs; check method and thread count.

        With ``hold`` the caller is about to release the GIL and must clear busy.
        """
        global TEAM_STARTED
        if not self.ready:
            raise RuntimeError("Engine: not built (Engine.__new__ without __init__); use "
                               "ParticleSystem, or Engine(...) with its arguments")
        if self.busy:
            raise RuntimeError("dempar: this system is in use by a call from another thread; "
                               "calls on one system must not overlap (ParticleSystem serialises them)")
        if not (CRITICAL <= method <= UNPROTECTED):
            raise ValueError(f"method code must be {CRITICAL}..{UNPROTECTED}, got {method}")
        if not (1 <= threads <= MAX_TEAM):
            raise ValueError(f"threads must be 1..{MAX_TEAM}, got {threads}")
        if threads > 1:
            # under the GIL: calls on two systems from two threads may start teams
            # at once (a schedule's T chunks count too; a child then runs one
            # thread where it need not, which is harmless)
            TEAM_STARTED = True
        if hold:
            self.busy = 1
        return 0

    def _check_error(self):
        """Raise MemoryError for allocation failures; other errors are returned by pop_error()."""
        if self.st.err == E_NOMEM:
            self.st.err = E_NONE
            forget_capacities(&self.st)
            raise MemoryError("dempar: out of memory while building neighbour lists")
        if self.st.err == E_LISTSIZE:
            self.st.err = E_NONE
            forget_capacities(&self.st)
            raise MemoryError("dempar: neighbour list exceeds 2**31 entries")

    def pop_error(self):
        """(code, a, b, value) of the error kept since the last call, and clear it.

        For overlaps a, b are the caller ids of the pair; for escapes a is the caller
        id and b the axis; for non-finite states a is the caller id and b 0 for a
        velocity, 1 + axis for a position beyond +-1e300.
        """
        self._enter()
        cdef State* s = &self.st
        code = s.err
        if code == E_NONE:
            return (0, -1, -1, 0.0)
        out = (code, int(s.err_a), int(s.err_b), s.err_val)
        s.err = E_NONE
        return out

    cdef object _get3(self, double* p):
        out = np.empty((self.st.n, 3))
        cdef double[:, ::1] o = out
        cdef int i
        for i in range(self.st.n):
            o[self.st.ids[i], 0] = p[3*i]
            o[self.st.ids[i], 1] = p[3*i+1]
            o[self.st.ids[i], 2] = p[3*i+2]
        return out

    cdef int _check3(self, str name, double[:, ::1] val) except -1:
        """Refuse an (n, 3) array of the wrong shape or with a non-finite value."""
        if val.shape[0] != self.st.n or val.shape[1] != 3:
            raise ValueError(f"{name}: expected shape ({self.st.n}, 3), got ({val.shape[0]}, {val.shape[1]})")
        if not _within(val):
            raise ValueError(f"{name}: not finite, or beyond +-1e300")
        return 0

    cdef int _set3(self, double* p, double[:, ::1] val) except -1:
        """p[internal row] = val[caller row], for a val that _check3 accepted."""
        cdef int i
        for i in range(self.st.n):
            p[3*i] = val[self.st.ids[i], 0]
            p[3*i+1] = val[self.st.ids[i], 1]
            p[3*i+2] = val[self.st.ids[i], 2]

    # ------------------------------------------------------------ state access

    @property
    def n(self):
        return self.st.n

    @property
    def friction(self):
        return bool(self.st.friction)

    def positions(self):
        """(n, 3) positions in caller order, periodic axes wrapped into [lo, hi)."""
        self._enter()
        out = self._get3(self.st.x)
        for a in range(3):
            if self.st.periodic[a]:
                # only centres outside [lo, hi) move: lo + mod(x - lo, L) would round
                # the others to the size of lo (x = 1.95 read 1.94995 with lo = -1e12)
                c = out[:, a]
                outside = (c < self.st.lo[a]) | (c >= self.st.hi[a])
                w = self.st.lo[a] + np.mod(c[outside] - self.st.lo[a], self.st.L[a])
                # a hair below lo rounds up to hi: that is lo
                w[w >= self.st.hi[a]] = self.st.lo[a]
                c[outside] = w
        return out

    cdef object _stored_images(self):
        """(n, 3) int64 crossings counted at the builds, caller order (zeros without img)."""
        out = np.zeros((self.st.n, 3), dtype=np.int64)
        cdef int64_t[:, ::1] o = out
        cdef int i, a
        if self.st.img != NULL:
            for i in range(self.st.n):
                for a in range(3):
                    o[self.st.ids[i], a] = self.st.img[3*i+a]
        return out

    def images(self):
        """(n, 3) int64 net box crossings in caller order, +1 out through hi, -1 through lo
        (0 on an axis that is not periodic), matching positions(): positions() + images()
        x L is unwrapped_positions() to rounding."""
        self._enter()
        out = self._stored_images()
        if self.st.img != NULL:
            # builds count the crossings; one since the last build is counted here, as
            # positions() wraps that coordinate on reading (by whole box lengths)
            x, shown = self._get3(self.st.x), self.positions()
            for a in range(3):
                if self.st.periodic[a]:
                    out[:, a] += np.rint((x[:, a] - shown[:, a]) / self.st.L[a]).astype(np.int64)
        return out

    def unwrapped_positions(self):
        """(n, 3) positions in caller order as if no periodic axis had wrapped them:
        the stored coordinate plus the builds' crossing counts x box length."""
        self._enter()
        out = self._get3(self.st.x)
        if self.st.img != NULL:
            out += self._stored_images() * np.array([self.st.L[0], self.st.L[1], self.st.L[2]])
        return out

    def velocities(self):
        self._enter()
        return self._get3(self.st.v)

    cdef int _hold(self, fixed) except -1:
        """Make the spheres of ``fixed`` ((n,) bool, caller order, or None) the fixed
        ones: the kick masses and the uniform shortcuts (which they rule out)."""
        cdef State* s = &self.st
        cdef Py_ssize_t i, n = s.n
        cdef double* km
        cdef const unsigned char[::1] held
        if fixed is not None and not s.has_fixed:
            km = <double*>malloc(max(n, 1) * sizeof(double))
            if km == NULL:
                raise MemoryError(f"cannot allocate the state of {n} particles")
            s.kmass = km
            s.has_fixed = 1
        elif fixed is None and s.has_fixed:
            free(s.kmass)
            s.kmass = s.mass
            s.has_fixed = 0
        if fixed is not None:
            held = np.ascontiguousarray(fixed, dtype=np.uint8)
            for i in range(n):
                s.kmass[i] = INFINITY if held[s.ids[i]] else s.mass[i]
        # the kicks read kmass per particle with fixed spheres: no uniform shortcut
        s.uniform_mass = n > 0 and fixed is None
        for i in range(1, n):
            if s.mass[i] != s.mass[0]:
                s.uniform_mass = 0
                break
        s.uniform_inertia = s.uniform_mass
        for i in range(1, n):
            if s.rad[i] != s.rad[0]:
                s.uniform_inertia = 0
                break
        return 0

    def set_fixed(self, fixed):
        """Hold the spheres of ``fixed`` ((n,) bool, caller order; None or all False:
        none) from now on; those newly held must be at rest."""
        self._enter()
        fixed = _fixed_arg(fixed, self.st.n)
        if fixed is not None:
            self._refuse_moving_fixed("velocities", self._get3(self.st.v), fixed)
            if self.st.friction:
                self._refuse_moving_fixed("angular velocities", self._get3(self.st.om), fixed)
        self._hold(fixed)

    def fixed(self):
        """(n,) bool in caller order: the spheres the kicks leave at rest (None if none)."""
        self._enter()
        if not self.st.has_fixed:
            return None
        out = np.zeros(self.st.n, dtype=bool)
        ids = np.empty(self.st.n, dtype=np.int64)
        if self.st.n:
            memcpy(<void*>cnp.PyArray_DATA(ids), self.st.ids, self.st.n * sizeof(int64_t))
        out[ids] = self._fixed_rows()
        return out

    cdef object _fixed_rows(self):
        """(n,) bool in internal order: the rows whose kick mass is inf."""
        km = np.empty(self.st.n)
        if self.st.n:
            memcpy(<void*>cnp.PyArray_DATA(km), self.st.kmass, self.st.n * sizeof(double))
        return np.isinf(km)

    cdef int _refuse_moving_fixed(self, str name, val, held=None) except -1:
        """Refuse a nonzero velocity (caller order) for a fixed sphere (of ``held``,
        caller order, if given)."""
        if held is None and self.st.has_fixed:
            held = self.fixed()
        if held is not None:
            bad = np.flatnonzero(held & (np.asarray(val) != 0).any(axis=1))
            if bad.size:
                raise ValueError(f"{name}: particle {int(bad[0])} is fixed and must be at "
                                 f"rest, got {np.asarray(val)[bad[0]].tolist()}")
        return 0

    def forces(self):
        self._enter()
        return self._get3(self.st.f)

    def angular_velocities(self):
        self._enter()
        return self._get3(self.st.om) if self.st.friction else None

    def torques(self):
        self._enter()
        return self._get3(self.st.tq) if self.st.friction else None

    def set_forces(self, double[:, ::1] f, tq=None):
        """Overwrite the stored forces (and torques, with friction), caller order.

        These are what the next step's first half-kick uses.
        """
        self._enter()
        self._check3("forces", f)
        if self.st.tq != NULL:
            if tq is None:
                raise ValueError("set_forces: a frictional system needs its torques too")
            self._check3("torques", tq)
            self._set3(self.st.tq, tq)
        self._set3(self.st.f, f)

    def set_velocities(self, double[:, ::1] v):
        self._enter()
        self._check3("velocities", v)
        self._refuse_moving_fixed("velocities", v)
        self._set3(self.st.v, v)

    def set_angular_velocities(self, double[:, ::1] w):
        self._enter()
        if self.st.om == NULL:
            raise ValueError("angular velocities: a frictionless system carries no rotation")
        self._check3("angular velocities", w)
        self._refuse_moving_fixed("angular velocities", w)
        self._set3(self.st.om, w)

    def set_positions(self, double[:, ::1] x):
        self._enter()
        self._check3("positions", x)
        _check_reach(x, self.st.periodic, self.st.lo, self.st.L)
        self._set3(self.st.x, x)
        if self.st.img != NULL:
            # the positions given are the unwrapped ones from here on: the build below
            # counts how far each lies outside the box
            memset(self.st.img, 0, 3 * self.st.n * sizeof(int))
        self.busy = 1
        try:
            with nogil:
                rebuild(&self.st, 1)
        finally:
            self.busy = 0
        self._check_error()

    def set_model(self, double kn, double gamma_n, double friction, double gamma_t, gravity,
                  double dt, bint hertz=False):
        """Change the contact law, gravity and time step (as ParticleSystem's setters
        checked them); whether there is friction cannot change (it decides the arrays)."""
        cdef State* s = &self.st
        cdef int a
        self._enter()
        gravity = tuple(gravity)
        if (friction > 0.0) != bool(self.st.friction):
            raise ValueError("Engine: friction cannot be turned on or off (it decides "
                             "whether rotation is stored)")
        _check_model(kn, gamma_n, friction, gamma_t, s.skin, gravity, dt)
        s.kn = kn; s.gn = gamma_n; s.xmu = friction; s.gt = gamma_t; s.dt = dt
        s.hertz = hertz
        for a in range(3):
            s.grav[a] = gravity[a]

    def rotation_state_bytes(self):
        """Bytes held for angular velocities and torques (0 without friction)."""
        self._enter()
        return 2 * 3 * 8 * self.st.n if self.st.om != NULL else 0

    def state_arrays(self):
        """Internal-order copies of every per-particle array, for exact checkpoints.

        Keys: x, v, f, x0 (positions at the last list build), radius, mass, ids,
        omega, torque with friction, image (int32 box crossings) with a periodic axis,
        and fixed (bool) with fixed spheres.
        """
        self._enter()
        cdef State* s = &self.st
        n = s.n
        d = {}
        fields = [("x", <size_t>s.x, 3), ("v", <size_t>s.v, 3), ("f", <size_t>s.f, 3),
                  ("x0", <size_t>s.x0, 3), ("radius", <size_t>s.rad, 1), ("mass", <size_t>s.mass, 1)]
        if s.friction:
            fields += [("omega", <size_t>s.om, 3), ("torque", <size_t>s.tq, 3)]
        for name, p, w in fields:
            a = np.empty((n, 3)) if w == 3 else np.empty(n)
            if n:
                memcpy(<void*>cnp.PyArray_DATA(a), <void*><size_t>p, w * n * sizeof(double))
            d[name] = a
        ids = np.empty(n, dtype=np.int64)
        if n:
            memcpy(<void*>cnp.PyArray_DATA(ids), s.ids, n * sizeof(int64_t))
        d["ids"] = ids
        if s.has_fixed:
            d["fixed"] = self._fixed_rows()
        if s.img != NULL:
            img = np.empty((n, 3), dtype=np.int32)
            if n:
                memcpy(<void*>cnp.PyArray_DATA(img), s.img, 3 * n * sizeof(int))
            d["image"] = img
        return d

    def load_state_arrays(self, d):
        """Overwrite the dynamic state with arrays from state_arrays() (internal order).

        The engine must have been built from ``d["x0"]`` in the same order, so that
        its cell order and neighbour list are those of the saved run.
        """
        self._enter()
        cdef State* s = &self.st
        cdef int n = s.n
        cdef const double[:, ::1] a
        cdef const int64_t[::1] ids = np.ascontiguousarray(d["ids"], dtype=np.int64)
        names = [("x", <size_t>s.x), ("v", <size_t>s.v), ("f", <size_t>s.f)]
        if s.friction:
            names += [("omega", <size_t>s.om), ("torque", <size_t>s.tq)]
        arrays = []
        for name, p in names:
            arr = np.ascontiguousarray(d[name], dtype=np.float64)
            if arr.shape != (n, 3):
                raise ValueError(f"state {name}: expected shape ({n}, 3), got {arr.shape}")
            if not _within(arr):
                raise ValueError(f"state {name}: not finite, or beyond +-1e300")
            if s.has_fixed and name in ("v", "omega"):
                bad = np.flatnonzero(self._fixed_rows() & (arr != 0).any(axis=1))
                if bad.size:
                    raise ValueError(f"state {name}: row {int(bad[0])} is a fixed sphere's "
                                     "and must be zero")
            arrays.append((arr, p))
        if ids.shape[0] != n or (n and (np.sort(np.asarray(ids)) != np.arange(n)).any()):
            raise ValueError("state ids: not a permutation of the particle indices")
        cdef const int[:, ::1] im
        img = None
        if s.img != NULL and d.get("image") is not None:
            img = np.asarray(d["image"])
            if img.dtype.kind not in "iu" or img.shape != (n, 3):
                raise ValueError(f"state image: expected ({n}, 3) integers, got {img.shape} "
                                 f"{img.dtype}")
            if n and not (np.abs(img) <= 2**30).all():
                raise ValueError("state image: box crossings beyond +-2**30")
            if n and (img[:, [q for q in range(3) if not s.periodic[q]]] != 0).any():
                raise ValueError("state image: crossings on an axis that is not periodic")
            img = np.ascontiguousarray(img, dtype=np.intc)
        if n:
            for arr, p in arrays:
                a = arr
                memcpy(<void*><size_t>p, &a[0, 0], 3 * n * sizeof(double))
            memcpy(s.ids, &ids[0], n * sizeof(int64_t))
            if img is not None:
                im = img
                memcpy(s.img, &im[0, 0], 3 * n * sizeof(int))

    # ------------------------------------------------------------ kernels

    def run(self, nsteps_, method_, threads_):
        """Advance up to nsteps; returns steps done. Errors stop after the failing step."""
        cdef int nsteps = _int_arg("nsteps", nsteps_), method = _int_arg("method", method_)
        cdef int threads = _int_arg("threads", threads_)
        cdef int done = 0, rc
        cdef Frictionless* a = NULL
        cdef Frictional* b = NULL
        self._enter(True, method, threads)
        try:
            with nogil:
                if self.st.friction:
                    rc = run_steps(b, &self.st, nsteps, method, threads, &done)
                else:
                    rc = run_steps(a, &self.st, nsteps, method, threads, &done)
        finally:
            self.busy = 0
        self.steps_total += done
        self._check_error()
        return done

    def compute_forces(self, method_, threads_):
        """Rebuild the list if needed and evaluate all forces for the current state."""
        cdef int method = _int_arg("method", method_), threads = _int_arg("threads", threads_)
        cdef Frictionless* a = NULL
        cdef Frictional* b = NULL
        self._enter(True, method, threads)
        try:
            with nogil:
                if self.st.friction:
                    forces_now(b, &self.st, method, threads)
                else:
                    forces_now(a, &self.st, method, threads)
        finally:
            self.busy = 0
        self._check_error()

    def rebuild(self, threads_=1):
        """Force a neighbour-list rebuild now (reorders the internal arrays)."""
        cdef int threads = _int_arg("threads", threads_)
        self._enter(True, CRITICAL, threads)
        try:
            with nogil:
                rebuild(&self.st, threads)
        finally:
            self.busy = 0
        self._check_error()

    def contacts(self):
        """(pair contacts, wall contacts, pair sum, wall sum) in the current state:
        contacts have overlap > 0; kn / 2 times each sum is the normal springs'
        energy: the squared overlaps d^2, or with Hertz (2/5) kn sqrt(R_eff) d^(5/2)
        each, so 0.8 sqrt(R_eff) d^(5/2)."""
        cdef State* s = &self.st
        cdef int i, j, a
        cdef Py_ssize_t e
        cdef double rs, d, rsq
        cdef double br[3]
        cdef double sq_pair = 0.0, sq_wall = 0.0
        cdef long long npair = 0, nwall = 0
        self._enter(True)
        try:
            with nogil:
                for i in range(s.n):
                    for e in range(s.seg[8*i], s.seg[8*i + 8]):
                        rsq = entry_branch(s, i, e, &j, br)
                        rs = s.rad[i] + s.rad[j]
                        if rsq < rs * rs:
                            npair += 1
                            sq_pair += spring_energy(s, rs - sqrt(rsq), s.rad[i] * s.rad[j] / rs)
                    for a in range(3):
                        if s.has_lo[a] or s.has_hi[a]:
                            d = wall_gap(s, i, a)
                            if d * d <= s.rad[i] * s.rad[i]:
                                nwall += 1
                                sq_wall += spring_energy(s, s.rad[i] - fabs(d), s.rad[i])
        finally:
            self.busy = 0
        return int(npair), int(nwall), sq_pair, sq_wall

    def sums(self, double gx, double gy, double gz):
        """(sum m |v|^2, sum (2/5) m r^2 |w|^2 (0 without friction), sum m g.x) in one
        pass over the stored order, which a checkpoint keeps: a run's energies, and
        those of its restart, do not depend on the thread count or the split into calls.
        ``g.x`` takes the stored coordinates: with gravity along a periodic axis it is
        no potential (the caller refuses that case)."""
        cdef State* s = &self.st
        cdef Py_ssize_t i
        cdef const double* v
        cdef const double* x
        cdef double mv2 = 0.0, iw2 = 0.0, mgx = 0.0
        self._enter(True)
        try:
            with nogil:
                for i in range(s.n):
                    v = s.v + 3 * i
                    x = s.x + 3 * i
                    mv2 += s.mass[i] * (v[0]*v[0] + v[1]*v[1] + v[2]*v[2])
                    mgx += s.mass[i] * (gx * x[0] + gy * x[1] + gz * x[2])
                if s.friction:
                    for i in range(s.n):
                        v = s.om + 3 * i
                        iw2 += (0.4 * s.mass[i] * s.rad[i] * s.rad[i]
                                * (v[0]*v[0] + v[1]*v[1] + v[2]*v[2]))
        finally:
            self.busy = 0
        return mv2, iw2, mgx

    def contact_list(self):
        """The contacts of the current state, with the tests of contacts(): the touching
        pairs as (caller ids (M, 2), branch vectors x_a - x_b across the periodic image
        (M, 3), overlaps (M,)) in the order of the half list, then the wall contacts as
        (caller ids (K,), axes (K,), signed gaps (K,): the centre from the nearer wall,
        + from lo, - from hi; the overlap is radius - |gap|)."""
        cdef State* s = &self.st
        cdef int i, j, a
        cdef Py_ssize_t e, k = 0, m, q = 0, mw
        cdef double rs, rsq, d
        cdef double br[3]
        self._enter()
        m, mw = self.contacts()[:2]
        rows = np.empty((m, 2), dtype=np.int64)
        branch = np.empty((m, 3))
        over = np.empty(m)
        wids = np.empty(mw, dtype=np.int64)
        waxes = np.empty(mw, dtype=np.int64)
        wgap = np.empty(mw)
        cdef int64_t[:, ::1] rv = rows
        cdef double[:, ::1] bv = branch
        cdef double[::1] ov = over
        cdef int64_t[::1] wv = wids
        cdef int64_t[::1] av = waxes
        cdef double[::1] gv = wgap
        for i in range(s.n):
            for a in range(3):
                if s.has_lo[a] or s.has_hi[a]:
                    d = wall_gap(s, i, a)
                    if d * d <= s.rad[i] * s.rad[i] and q < mw:
                        wv[q] = s.ids[i]
                        av[q] = a
                        gv[q] = d
                        q += 1
            for e in range(s.seg[8*i], s.seg[8*i + 8]):
                rsq = entry_branch(s, i, e, &j, br)
                rs = s.rad[i] + s.rad[j]
                # the test and the overlap exactly as in contacts()
                if rsq < rs * rs and k < m:
                    rv[k, 0] = s.ids[i]
                    rv[k, 1] = s.ids[j]
                    bv[k, 0] = br[0]
                    bv[k, 1] = br[1]
                    bv[k, 2] = br[2]
                    ov[k] = rs - sqrt(rsq)
                    k += 1
        return rows[:k], branch[:k], over[:k], wids[:q], waxes[:q], wgap[:q]

    def timings(self):
        """Accumulated seconds per phase since construction or reset_timings()."""
        self._enter()
        return {"integrate": self.st.t_integrate, "neighbour": self.st.t_neigh,
                "force": self.st.t_force}

    def reset_timings(self):
        self._enter()
        self.st.t_integrate = 0.0
        self.st.t_neigh = 0.0
        self.st.t_force = 0.0
        memset(self.st.tbusy, 0, sizeof(self.st.tbusy))

    def thread_timings(self):
        """Busy seconds per thread of the last team since reset_timings(), barrier waits left out.

        A dict of arrays, one entry per thread: ``force`` (the pair loop and its
        accumulation) and ``integrate`` (drift, walls, gravity and kicks).
        """
        self._enter()
        cdef int t, T = min(max(self.st.threads_used, 1), MAX_TEAM)
        return {"force": np.array([self.st.tbusy[8 * t] for t in range(T)]),
                "integrate": np.array([self.st.tbusy[8 * t + 1] for t in range(T)])}

    @property
    def threads_used(self):
        """Threads the OpenMP runtime gave the last force region."""
        self._enter()
        return self.st.threads_used

    @property
    def builds(self):
        """Neighbour-list builds so far."""
        self._enter()
        return self.st.nbuild

    def set_steps_total(self, k_):
        """Start the step count at k (a restored state's)."""
        cdef long long k = _int_arg("steps", k_)
        self._enter()
        if not 0 <= k <= 2**62:
            raise ValueError(f"steps must be in 0..2**62, got {k}")
        self.steps_total = k

    def take_state(self, Engine other not None):
        """Take other's whole state (other gets this one's), so that a system can put
        back a saved state without replacing the engine object its users hold."""
        cdef State tmp
        cdef long long k
        self._enter()
        other._enter()
        memcpy(&tmp, &self.st, sizeof(State))
        memcpy(&self.st, &other.st, sizeof(State))
        memcpy(&other.st, &tmp, sizeof(State))
        k = self.steps_total
        self.steps_total = other.steps_total
        other.steps_total = k

    def counters(self):
        """The rebuild count, phase timings and per-thread busy times, for set_counters."""
        self._enter()
        return (self.st.nbuild, self.st.threads_used, self.st.t_integrate, self.st.t_neigh,
                self.st.t_force, bytes((<char*>self.st.tbusy)[:sizeof(self.st.tbusy)]))

    def set_counters(self, c):
        """Put back counters() (a system restored after a refused change keeps them)."""
        self._enter()
        c = tuple(c)
        if len(c) != 6 or not isinstance(c[5], bytes):
            raise ValueError("counters: expected the 6-tuple that counters() returns")
        cdef bytes tb = c[5]
        if len(tb) != sizeof(self.st.tbusy):
            raise ValueError(f"counters: thread times of {len(tb)} bytes, expected "
                             f"{sizeof(self.st.tbusy)}")
        cdef int nbuild = c[0], used = c[1]
        cdef double ti = c[2], tn = c[3], tf = c[4]
        if nbuild < 0 or not 0 <= used <= MAX_TEAM:
            raise ValueError(f"counters: builds {nbuild} must be >= 0 and threads {used} in 0..{MAX_TEAM}")
        self.st.nbuild, self.st.threads_used = nbuild, used
        self.st.t_integrate, self.st.t_neigh, self.st.t_force = ti, tn, tf
        memcpy(self.st.tbusy, <char*>tb, sizeof(self.st.tbusy))

    def force_outer_axis(self, axis_):
        """Cut the rows across ``axis`` (0, 1, 2) from the next rebuild on, or -1: the
        axis with the most cells (the default).  For experiments such as
        bench/cell_order.py; results differ at the last bit from the default order.
        """
        cdef int axis = _int_arg("axis", axis_)
        self._enter()
        if not -1 <= axis <= 2:
            raise ValueError(f"axis must be -1, 0, 1 or 2, got {axis}")
        self.st.forced_outer = axis
        self.st.stale = 1

    @property
    def forced_outer_axis(self):
        """The axis force_outer_axis() set, or -1 (the default choice)."""
        return self.st.forced_outer

    def cell_strides(self):
        """Stride of each axis in the cell index: cell (q0, q1, q2) is sum q_a stride_a.

        The largest is the axis with the most cells, whose layers the row chunks
        are cut from (``cell_order`` in _kernels.pyx).
        """
        self._enter()
        return (self.st.cs[0], self.st.cs[1], self.st.cs[2])

    def grid(self):
        """Current cell grid: counts per axis, lower corner, cell widths."""
        self._enter()
        return ((self.st.nc[0], self.st.nc[1], self.st.nc[2]),
                (self.st.clo[0], self.st.clo[1], self.st.clo[2]),
                (self.st.cw[0], self.st.cw[1], self.st.cw[2]))

    def half_list(self):
        """(i, j, image code) of every half-list entry, internal indices, plus cell_of."""
        self._enter()
        cdef State* s = &self.st
        cdef Py_ssize_t total = s.seg[8 * s.n] if s.n else 0, e
        cdef int i
        ii = np.empty(total, dtype=np.int64)
        jj = np.empty(total, dtype=np.int64)
        cc = np.empty(total, dtype=np.int64)
        cells = np.empty(s.n, dtype=np.int64)
        cdef int64_t[::1] iv = ii, jv = jj, cv = cc, ce = cells
        for i in range(s.n):
            ce[i] = s.cell_of[i]
            for e in range(s.seg[8*i], s.seg[8*i + 8]):
                iv[e] = i
                jv[e] = s.hent[e] >> 5
                cv[e] = s.hent[e] & 31
        return ii, jj, cc, cells

    def schedule(self, method_, T_):
        """Replay method's chunk loops for T chunks, recording every force write.

        Returns a dict of arrays, one row per write: ``loc`` (buffer * n + internal
        particle; buffer 0 is the shared force array, 1 + t the private buffer of
        chunk t), ``chunk`` (for multicolour the piece, of PIECES * T), ``phase``
        (colour for multicolour; 0 accumulate and 1 reduce for private; else 0),
        ``mode`` (0 plain, 1 atomic, 2 critical).
        """
        cdef int method = _int_arg("method", method_), T = _int_arg("T", T_)
        cdef Recorder r
        memset(&r, 0, sizeof(Recorder))
        r.store = True
        self._enter(True, method, T)
        try:
            with nogil:
                replay(&self.st, method, T, &r, NULL)
        finally:
            self.busy = 0
        self._check_error()
        try:
            if r.err:
                raise MemoryError("dempar: out of memory while recording a schedule")
            n = r.len
            out = {"loc": np.empty(n, np.int64), "chunk": np.empty(n, np.int32),
                   "phase": np.empty(n, np.int32), "mode": np.empty(n, np.uint8)}
            if n:
                memcpy(<void*>cnp.PyArray_DATA(out["loc"]), r.loc, n * sizeof(int64_t))
                memcpy(<void*>cnp.PyArray_DATA(out["chunk"]), r.chunk, n * sizeof(int))
                memcpy(<void*>cnp.PyArray_DATA(out["phase"]), r.phase, n * sizeof(int))
                memcpy(<void*>cnp.PyArray_DATA(out["mode"]), r.mode, n)
            return out
        finally:
            free(r.loc); free(r.chunk); free(r.phase); free(r.mode)

    cdef int _plan(self, int method, int T) except -1:
        """Make method's plan for T chunks (for the schedule tools)."""
        self._enter(True, method, T)
        try:
            with nogil:
                plan(&self.st, method, T)
        finally:
            self.busy = 0
        self._check_error()
        return 0

    def work_counts(self, method_, T_):
        """The pair-loop work of each chunk, for the schedule model.

        Replays method's chunk loops on T chunks (as :meth:`schedule` does) and
        returns an int64 array of shape (3, phases, T): list entries walked,
        entries touching in the current state (the ones that run the contact
        law and write), and touching entries whose writes take the critical
        section.  Phases are the colours for multicolour (a chunk's own pieces),
        else one; private's reduction is not counted.
        """
        cdef int method = _int_arg("method", method_), T = _int_arg("T", T_)
        cdef Recorder r
        cdef int64_t[:, :, ::1] w
        self._plan(method, T)
        out = np.zeros((3, self.st.ncol if method == COLOUR else 1, T), dtype=np.int64)
        if out.size == 0:
            return out
        w = out
        memset(&r, 0, sizeof(Recorder))
        self._enter(True, method, T)
        try:
            with nogil:
                replay(&self.st, method, T, &r, &w[0, 0, 0])
        finally:
            self.busy = 0
        self._check_error()
        return out

    def private_bands(self, T_):
        """Rows that each chunk of ``private`` on T chunks collects in its buffer.

        Returns an int array of shape (T, 2, 2): chunk t buffers the internal rows
        ``[b[t, 0, 0], b[t, 0, 1])`` and ``[b[t, 1, 0], b[t, 1, 1])`` (empty when
        start == end), which its buffer zeroing and the reduction cover.
        """
        cdef int T = _int_arg("T", T_)
        cdef State* st = &self.st
        cdef int t, h
        self._plan(PRIVATE, T)
        out = np.zeros((T, 2, 2), dtype=np.int64)
        for t in range(T):
            for h in range(4):
                out[t, h // 2, h % 2] = st.band[4 * t + h]
        return out

def fail_allocations(int k, bint only=False):
    """Tests only: let the next k array growths succeed and fail the rest (-1: none fail).

    With ``only``, fail the growth after those k alone and let all later ones
    succeed: a single failure that a later one cannot cover for.  Exercises the
    out-of-memory paths, which real machines rarely reach.  Returns the growths
    attempted under the previous setting.
    """
    global ALLOC_BUDGET, ALLOC_USED, ALLOC_ONLY
    used = ALLOC_USED
    ALLOC_BUDGET = k
    ALLOC_USED = 0
    ALLOC_ONLY = only
    return used


def openmp_enabled():
    """Whether the kernels were compiled with OpenMP."""
    return bool(dp_openmp_enabled())


def openmp_version():
    """The _OPENMP date macro of the build (e.g. 201511), 0 without OpenMP."""
    return dp_openmp_version()


def max_threads():
    """omp_get_max_threads() of the runtime (1 without OpenMP)."""
    return omp_get_max_threads()


def cpu_has_avx2():
    """Whether the CPU running this process (and its OS) supports AVX2."""
    return bool(dp_cpu_has_avx2())


def built_for_avx2():
    """Whether this build of the kernels was compiled for AVX2 (it then needs it to run)."""
    return bool(dp_built_for_avx2())
