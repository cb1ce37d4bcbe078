"""The report's methods section, generated from the configuration, and the errata notes.

Every number here comes from the validated configuration (or, in the errata, from the
thesis values file): the success criterion (``evaluate.success``), the cost
(:mod:`rwip.criteria`'s definition with ``ocp.Q``, ``ocp.R``, ``ocp.dt``), the OCP and
sampling settings, the filter rules, the evaluation and the rig trials. The errata of
docs/errata.md that explain differences from the thesis are prose templates
(:data:`ERRATA`) whose values are filled in from the same sources.
"""

from __future__ import annotations

import math
import re
from typing import Any

import rwip.criteria as cost_module
from rwip.config.schema import RwipConfig
from rwip.report.published import Published

#: docs/errata.md, as the report states it: ``(title, template)``; ``{…}`` fields are
#: filled by :func:`errata_text` from the configuration and the thesis values, so no
#: number is typed here.
ERRATA: tuple[tuple[str, str], ...] = (
    ("Wheel inertia (erratum E1)",
     "Table 4.1 prints the wheels' spin inertia as {I_w_thesis:g} kg m², a factor-ten typo: the steel, "
     "rim-weighted wheel described in §2.2 has a spin inertia between that of a disk and a ring of its mass "
     "and radius, and the lab's simulator of the same rig uses ten times the printed value. rwip uses "
     "{I_w:g} kg m² (spin), {I_wt:g} kg m² (transverse) and the motor rotor's {I_rotor:g} kg m²; with the "
     "printed value the wheels would reach their speed limit within tens of milliseconds of full current. "
     "This is the one Table 4.1 row expected to differ by a factor of about {I_w_ratio:.0f}."),
    ("Gravity sign (erratum E2)",
     "Eq 3.5 with gravity along −z gives the potential of a hanging pendulum; the rig is inverted, so "
     "gravity destabilises and the springs restore. With the nominal parameters the springs outweigh "
     "gravity on both axes (k1 = {k1:g}, k2 = {k2:g} N m/rad against m_p g l_p = {mgl:.3g} N m): the plant is "
     "open-loop stable and lightly damped. At the edge of the perturbation ranges (mass +{mass_max:.0f} %, "
     "springs {spring_min:+.0f} %) the weaker axis has k2 = {k2_min:.3g} N m/rad against about "
     "{mgl_max:.3g} N m, so θ2 can become open-loop unstable: this is why a network trained on the nominal "
     "plant fails on changed parameters (Tables 4.2-4.4)."),
    ("Equations 3.2, 3.9 and 4.4 (erratum E3)",
     "Eq 3.2 prints the passive rotation (sine signs transposed); rwip uses the active rotation "
     "R = Ry(θ1)·Rx(θ2). Eq 3.9 has typos: friction acts on velocities (b1 θ̇1, b2 θ̇2, b_w2 φ̇2 in the last "
     "row), and with wheel angles relative to the pendulum the motor torque enters the wheel rows only, "
     "its reaction on the pendulum coming through the mass matrix. Eq 4.4 integrates f(x, u), not l(x, u). "
     "The dynamics are derived once, symbolically, and every stage uses that one derivation."),
    ("Axis labels of Table 4.1 (erratum E4)",
     "Table 4.1 labels k1 and b1 'around x' while §3.1 puts θ1 about y; rwip pairs k1, b1 with θ1 and k2, b2 "
     "with θ2, as the lab's code does."),
    ("Changed parameters stay a physical body (erratum E5)",
     "Added mass sits at the mass holder, {holder:g} m above the joint: m_p, l_p and I_p change together "
     "(parallel-axis term), in the OCP data, the evaluation and the twin alike. Scaling m_p alone would leave "
     "an inertia no rigid body has."),
    ("Test sets (erratum E6)",
     "The thesis tests on {thesis_test} trajectories per set, headed 'random initial conditions', without "
     "saying whether they were filtered. rwip reports both readings: the headline is the robustness "
     "benchmark's random protocol ({random_n} states per set from the sampling box, none filtered, with the "
     "achievable ceiling beside every rate); for continuity the evaluate stage keeps {test_size} held-out "
     "clean OCP trajectories per set, where every state has an optimum to compare against (J/J_OCP). That "
     "filter keeps mostly stiff, easy plants, so it cannot tell a robust controller from a nominal one."),
    ("Rig failures with added mass (erratum E7)",
     "The thesis's rig runs with 300 g 'converge on an angle deviated from zero': a spring rest offset plus a "
     "heavier load needs a constant wheel torque, the wheels run into their speed limit, and the pendulum "
     "settles off zero. The digital twin has rest offsets (θ1₀ = {theta1_0:g}, θ2₀ = {theta2_0:g} rad), the "
     "speed limit, sensor noise and quantisation and a {delay} sample actuation delay, so it can show this; "
     "the simulator of the evaluation is the clean model. Rig kind of this run: {rig_kind}."),
)



def _memory(arch) -> str:
    """How a recurrent network sees the past (``model.<arch>.mode``)."""
    if getattr(arch, "mode", "window") == "stateful":
        chunk = f"trained in {arch.chunk}-step chunks" if arch.chunk else "trained on whole trajectories"
        return f"stateful (state carried from t = 0, {chunk})"
    return f"window of the last {arch.window} steps"

def _deg(rad: float) -> float:
    return rad * 180.0 / math.pi


def _rst_to_md(text: str) -> str:
    """reST literals (````x````) to Markdown code spans, roles (``:func:`x```) to plain code."""
    text = re.sub(r":[a-z]+:`([^`]+)`", r"`\1`", text)
    return text.replace("``", "`")


def cost_definition(cfg: RwipConfig) -> str:
    """The cost as :mod:`rwip.criteria` defines it, with this run's weights."""
    doc = _rst_to_md((cost_module.__doc__ or "").strip())
    paragraphs = [p.strip() for p in doc.split("\n\n") if p.strip()]
    formula = next((p for p in paragraphs if "J =" in p), "")
    prose = " ".join(" ".join(p.split()) for p in paragraphs if p is not formula and p is not paragraphs[0])
    q = ", ".join(f"{v:g}" for v in cfg.ocp.Q)
    r = ", ".join(f"{v:g}" for v in cfg.ocp.R)
    title = " ".join(paragraphs[0].split()) if paragraphs else ""
    return (f"**Cost** (`rwip.criteria.trajectory_cost`): {title} {formula.strip()} with Q = diag({q}), "
            f"R = diag({r}), dt = {cfg.ocp.dt:g} s. {prose} The same function scores the rig trials "
            "(Table 4.6), on the measured states and written currents.")


def errata_values(cfg: RwipConfig, pub: Published) -> dict[str, Any]:
    """The values :data:`ERRATA` refers to."""
    p = cfg.plant.params
    pert = cfg.sampling.perturbation
    rc = cfg.rig
    truth = rc.twin.truth
    mgl = p.m_p * p.g * p.l_p
    i_w_thesis = pub.table_4_1()["I_w"][0]
    return {
        "I_w_thesis": i_w_thesis, "I_w": p.I_w, "I_wt": p.I_wt, "I_rotor": p.I_rotor,
        "I_w_ratio": p.I_w / i_w_thesis if i_w_thesis else math.nan,
        "k1": p.k1, "k2": p.k2, "mgl": mgl, "mass_max": 100 * pert.mass_frac[1],
        "spring_min": 100 * (pert.spring_scale[0] - 1), "k2_min": p.k2 * pert.spring_scale[0],
        # The added mass sits at the holder height, so m g l grows with the mass's moment.
        "mgl_max": p.g * (p.m_p * p.l_p + pert.mass_frac[1] * p.m_p * cfg.plant.mass_holder_height),
        "holder": cfg.plant.mass_holder_height, "test_size": cfg.filter.test_size,
        "random_n": cfg.robustness.random.n,
        "thesis_test": pub.data_counts()[1],
        "theta1_0": truth.theta1_0 if truth.theta1_0 is not None else p.theta1_0,
        "theta2_0": truth.theta2_0 if truth.theta2_0 is not None else p.theta2_0,
        "delay": rc.twin.delay_steps, "rig_kind": rc.kind,
    }


def errata_text(cfg: RwipConfig, pub: Published) -> str:
    """:data:`ERRATA` filled in, as a Markdown bullet list."""
    values = errata_values(cfg, pub)
    return "\n".join(f"- **{title}.** {template.format(**values)}" for title, template in ERRATA)


def methods_text(cfg: RwipConfig) -> str:
    """The methods section (Markdown prose and bullets), every value from ``cfg``."""
    ocp, smp, flt, ev, mdl = cfg.ocp, cfg.sampling, cfg.filter, cfg.evaluate, cfg.model
    rc = cfg.rig
    s, f = ev.success, flt.final
    pert = smp.perturbation
    sets = ", ".join(f"{name} {st.n}{' (changed parameters)' if st.perturbed else ''}" for name, st in smp.sets.items())
    roles = ev.roles
    return "\n\n".join([
        f"Configuration: `scale={cfg.scale_name}`, rig `{rc.kind}`. Every number below is read from the "
        "composed configuration (`params.yaml`) this report was generated with.",
        "\n".join([
            f"- **Success criterion** (`evaluate.success`): a run succeeds when, on every sample of its final "
            f"{s.window:g} s, |θ1|, |θ2| ≤ {s.theta_max:g} rad ({_deg(s.theta_max):.2g}°) and |θ̇1|, |θ̇2| ≤ "
            f"{s.thetadot_max:g} rad/s, and no state is non-finite and |θ|, |θ̇| never exceed {s.blowup:g} "
            "(rad, rad/s) anywhere. Rig trials use the same rule on the measured states; a trial stopped by "
            "the safety layer fails.",
            "- " + cost_definition(cfg),
            f"- **OCP** ({_expert(ocp)}): horizon {ocp.horizon:g} s, RK4 at dt = {ocp.dt:g} s "
            f"({ocp.rk4_substeps} substep(s), "
            f"N = {ocp.n_steps}), |i| ≤ {ocp.u_max:g} A, |φ̇| ≤ {ocp.phidot_max:g} rad/s; solver `{ocp.solver}` "
            f"(tol {ocp.tol:g}, at most {ocp.max_iter} iterations, {ocp.max_cpu_time:g} s), initial guess "
            f"`{ocp.guess}`. Initial states uniform in |θ| ≤ {smp.theta_max:.4g} rad, |θ̇| ≤ "
            f"{smp.thetadot_max:g} rad/s, |φ̇| ≤ {smp.phidot_max:g} rad/s. Changed parameters: mass "
            f"+{100 * pert.mass_frac[0]:g}..{100 * pert.mass_frac[1]:g} %, springs "
            f"{100 * (pert.spring_scale[0] - 1):+g}..{100 * (pert.spring_scale[1] - 1):+g} %, joint friction "
            f"{100 * (pert.friction_scale[0] - 1):+g}..{100 * (pert.friction_scale[1] - 1):+g} %. Sets: {sets}.",
            f"- **Filter** (`filter`): converged{' (required)' if flt.require_converged else ' (not required)'}; "
            f"constraint violation ≤ {flt.max_constraint_violation:g}; settled over the final {f.window:g} s "
            f"(|θ| ≤ {f.theta_max:g} rad, |θ̇| ≤ {f.thetadot_max:g} rad/s); "
            + (f"log-cost outlier beyond median + {flt.cost_outlier_mad:g} MAD removed. "
               if flt.cost_outlier_mad is not None else "no cost-outlier rule. ")
            + f"Then {flt.test_size} clean trajectories per set are held out as the test set (seed {flt.seed}).",
            f"- **Networks** (`model`): FNN hidden {mdl.fnn.hidden} ({mdl.fnn.activation}); RNN "
            f"{mdl.rnn.layers}×{mdl.rnn.hidden}, head {mdl.rnn.head}, {_memory(mdl.rnn)}; LSTM "
            f"{mdl.lstm.layers}×{mdl.lstm.hidden}, head {mdl.lstm.head}, dropout {mdl.lstm.dropout:g}, "
            f"{_memory(mdl.lstm)}.",
            "- " + _aggregation(cfg),
            f"- **Evaluation** (`evaluate`): policies {', '.join(ev.policies + ev.extra_policies)} on the first "
            f"{ev.n_test} test trajectories of {', '.join(ev.sets)} (Tables 4.2/4.3: the first {ev.table_n}); "
            f"MPC on the first {ev.mpc.n_traj} with a {ev.mpc.horizon:g} s horizon. Roles: nominal NN = "
            f"{_role(cfg, roles.nominal_nn, 'fnn')}, RNN nominal NN = {_role(cfg, roles.rnn_nn, 'rnn')}, robust NN = "
            f"{_role(cfg, roles.robust_nn, 'lstm')}. Each "
            "trajectory runs on its own plant (its set's parameters); rates carry Wilson 95 % score intervals.",
            f"- **Rig trials** (`rig.trials`): {', '.join(rc.trials.policies)} from {rc.trials.n_positions} "
            f"initial positions (|θ| ≤ {rc.trials.theta_max:g} rad, at rest) with "
            f"{', '.join(str(m) for m in rc.trials.masses_g)} g added, {rc.trials.duration:g} s each, on the "
            f"`{rc.kind}` rig at {rc.rate_hz:g} Hz.",
        ]),
    ])


def _expert(ocp: Any) -> str:
    """Which expert made the data: the thesis's OCP or the stabilising one, its own weights
    and whether its optimum is bounded to the final window."""
    if ocp.terminal == "lqr":
        text = ("the stabilising expert, `ocp.terminal: lqr`: the final state weighted by each plant's own "
                "discrete Riccati solution; `ocp=thesis_4s` is the thesis's problem")
    else:
        text = "the thesis's exact problem, `ocp.terminal: none`, no terminal weight"
    if ocp.expert_Q is not None:
        text += (f"; it optimises its own state weights `ocp.expert_Q` = diag({', '.join(f'{v:g}' for v in ocp.expert_Q)})"
                 " (every cost reported here is the thesis's Q)")
    if ocp.window_box:
        text += "; its optimum is bounded to the final window where that is feasible (`ocp.window_box`)"
    return text


def _role(cfg: Any, policy: str, thesis_arch: str) -> str:
    """A role's policy, with its network where it is not the thesis's (``fnn``, ``rnn``,
    ``lstm``): the thesis's robust NN is an LSTM, this project's default an FNN."""
    job = cfg.train.jobs.get(policy)
    if job is None or job.arch == thesis_arch:
        return f"`{policy}`"
    return f"`{policy}` (an {job.arch.upper()}; the thesis's is an {thesis_arch.upper()})"


def _aggregation(cfg: Any) -> str:
    """The closed-loop aggregation rounds of the jobs that use them."""
    agg = cfg.train.aggregate
    jobs = [n for n, j in cfg.train.jobs.items() if j.aggregate]
    if not jobs or agg.rounds == 0:
        return "**Closed-loop aggregation** (`train.aggregate`): off."
    pl = agg.plants
    return (f"**Closed-loop aggregation** (`train.aggregate`, {', '.join(f'`{j}`' for j in jobs)}): "
            f"{agg.rounds} round(s) of {agg.rollouts} rollouts of the network from random states"
            f"{'' if agg.candidates is None else f' (the least settled of {agg.candidates} rolled out)'}, plants with "
            f"mass +{100 * pl.mass_frac[0]:g}..{100 * pl.mass_frac[1]:g} %, springs ×{pl.spring_scale[0]:g}.."
            f"{pl.spring_scale[1]:g}, friction ×{pl.friction_scale[0]:g}..{pl.friction_scale[1]:g}, rest offsets "
            f"{pl.rest_offset[0]:g}..{pl.rest_offset[1]:g} rad, rate noise {pl.sensor_noise:g} rad/s, "
            f"{pl.delay_steps} period(s) of actuation delay; every {agg.label_every}th visited state labelled by "
            f"the expert (the OCP above from that state on that plant)"
            f"{'' if agg.weight == 1 else f', its labels weighted {agg.weight:g} × an OCP trajectory step'}, "
            f"then {agg.epochs} fine-tuning epochs.")


__all__ = ["ERRATA", "methods_text", "errata_text", "errata_values", "cost_definition"]
