# Included by _kernels.pyx.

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
