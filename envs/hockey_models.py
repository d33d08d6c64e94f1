"""The GPREPS forward models of robot hockey target shooting (Kupcsik et al., AAAI 2013).

Three GPs (:class:`~torchreps.models.GPForwardModel`, ARD squared exponential, standardised,
hyperparameters by marginal likelihood), each learned from the real episodes' ``info``:

(a) **stick → control puck**: ω → the control puck's state ``[x, y, v_x, v_y]`` at ``release``
    seconds after it first moved (the mallet contact has ended by then; a swing that misses
    leaves it at rest where it was). The GP's inputs are not the 15 raw numbers of ω but what
    they do with the mallet (:meth:`HockeyForwardModels.stick_features`): the horizontal
    position and velocity of the mallet's centre at the end of the movement, where the DMP
    reaches (g, ġ), by forward kinematics of the arm, plus τ, and where and how the executed
    stroke meets the puck and moves through the impact (the arm's own dynamics and servos,
    simulated without the pucks). Both maps are the robot's own, known models; with them, 20
    episodes suffice where a GP on the raw ω (15 inputs) takes most of the variation for noise.
    The GP's outputs are that state in the frame of the line of centres at the touch, along
    which a frictionless hit launches the puck (:meth:`HockeyForwardModels.launch_frame`);
(b) **free sliding**: a puck's speed → the change of its position and velocity over ``step``
    seconds, along and across its direction of motion (the table has no rails and the pucks do
    not spin, so the slide depends neither on where the puck is nor on its heading, and by the
    mirror symmetry about its line of motion it does not turn: the GP learns the changes along
    it, as the residual from Coulomb friction with the task's μ
    (:meth:`HockeyForwardModels.slide_prior`). (Learning the across components too, which the
    data has at 1e-16, gave them the GP's noise floor, 3 mm per step: random sideways steps
    that made the control puck meet the target off-centre, d_T 2–3 cm short on average.)
(c) **puck–puck contact**: the angle of incidence of the control puck when the pucks touch (the
    sine of the angle between its velocity and the normal n from its centre to the target's)
    → both pucks' velocities ``release`` seconds after the touch and how far each moved in
    that time, in the contact frame (along n and across it) and in units of the incoming speed
    (the target puck rests until hit). The GP learns the residual from a prior mean, the
    frictionless impact of equal masses with the task's restitution e
    (:meth:`HockeyForwardModels.contact_prior`), so it predicts from the first contact on (with
    fewer than 3 contacts the prior alone).

The frames encode symmetries: the table's (no rails, pucks do not spin) in (b) and (c), and in
(c) also that an impact's outcome scales with the incoming speed (the contacts' spring-damper
restitution does not depend on it, see :mod:`._hockey_common`). The prior means of (b) and (c)
are the textbook physics with the task's μ and e; how the simulator differs from them is
learned.

Expected returns of artificial pairs (s, ω) come from L sampled trajectories each, drawn from
the predictive distributions at every prediction step, all M · L advanced together:

1. the post-hit state from (a);
2. steps of (b) while a puck moves (a puck slower than ``rest_speed`` has stopped); contact is
   detected geometrically: the control puck's straight segment of the step comes within two
   puck radii of the resting target, at the first such point of the segment;
3. at contact, (c) gives both pucks' states ``release`` seconds later;
4. the task's return, ``−min_t ‖x_ctrl(t) − b‖² − (d_T − d*)²``, with the closest approach
   measured on every segment and d_T where the target puck stops (the trajectory runs for
   ``horizon`` seconds; a puck still moving then is advanced to its Coulomb rest point).

Where the models' remaining error is (GPREPS at 40 real episodes, 100 samples of the current
policy, 2 ms time step). The simulator's impact noise does not limit the agreement: the same
100 ω with τ perturbed by 0.01 % give returns that correlate 0.98–1.0 with the first ones, and
a smoothed real return (a quadratic trend over ±0.3 % of τ, 12 runs per ω) 0.97–1.0 (seeds 0,
1, 2, 4, 9). With the real post-hit state in place of the stick model's, the sliding and
contact models' expected returns correlate 0.98–1.0 with the real ones on every seed (0–9);
from the real states 40 ms after the contact, 1.0. So the stick model's launch decides it. From
the planned mallet state alone its median errors, 0.63–0.90 % of speed and 0.9–3.6 mrad of
heading (seeds 0–11), are near the simulator's launch scatter (0.6 %), but a few launches 4–10
mrad off (glancing strokes, which the servos track millimetres beside their plan) carry most of
the error among returns whose standard deviation is only 0.016–0.09: correlation 0.69–0.98
(below 0.8 on seeds 0, 9 and 11), |bias| ≤ 0.009. With the executed stroke (the default
``stick_inputs``) the heading errors fall to 0.45–0.55 mrad and the correlation is 0.68–1.00 on
seeds 0–4, 9, 11, 12 (0.42–0.99 from the plan in the same runs): on the two below 0.8 the real
returns vary by only 0.010–0.011 (standard deviation), a 1–2 % launch-speed error's worth of
d_T. Stage by stage on those two (seeds 0 / 9, the GPs of that version): from the real post-hit
state 0.98 / 0.98, from the real state 50 ms before the contact 0.98, from the real states after
it 1.0, so the stick GP's launch carried the error, in speed (0.9 / 1.2 % RMS) and in a few
headings 3–8 mrad off (seed 0). Its outputs in the launch frame (:meth:`launch_frame`) and the
stroke's state at the impact's end as inputs took it to 0.89 / 0.81 on the same episodes, and
the touch's phase within its physics step (:meth:`stick_features`) to 0.97 / 0.95. In GPREPS
runs with all three (the default) the correlation at 40 episodes is 0.97 / 0.92 / 0.96 / 1.00 /
0.86 on seeds 0, 9, 4, 1, 13 (before: 0.68 / 0.69 / 0.88 / 0.95 / 0.93), |bias| ≤ 0.005 (seed
11: 1.00, but a few of its samples leave the joint limits and their exact penalty decides it;
before 0.93), and after 100 real episodes the policy mean's return on seeds 0, 9, 4 is −0.0070
/ −0.0073 / −0.0066 (before −0.0071 / −0.0089 / −0.0098), its median miss 3.0 / 2.1 / 3.1 cm
(before 2.1 / 3.1 / 3.1), contact on 100 / 100 / 99 % of the test contexts (before 100 %).

Parameters that leave the joint limits are not simulated by the task and get its penalty; their
ω → trajectory map is known (the DMP), so the models compute that penalty exactly instead of
learning it, and only valid episodes are learned from.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch

from torchreps.models import GPForwardModel, ReturnModel

from . import _hockey_common as hc
from .hockey import CTRL_START, HockeyTargetShooting

__all__ = ["HockeyForwardModels"]

_NAMES = ("stick", "slide", "contact")
#: The sliding model's outputs that the GP learns: the changes along the motion (position,
#: velocity) of ``[Δx_along, Δx_across, Δv_along, Δv_across]``; across, nothing changes.
_ALONG = [0, 2]
#: Speeds at which the sliding GP is tabulated (:meth:`HockeyForwardModels._tabulate_slide`).
_SLIDE_GRID = 2001


class HockeyForwardModels(ReturnModel):
    """GP forward models of :class:`~torchreps.envs.HockeyTargetShooting` for GPREPS.

    Args:
        task: the hockey task (its geometry, friction, DMP and limits).
        trajectories: L, sampled trajectories per artificial pair.
        step: prediction step of the sliding model (s).
        release: delay after the first motion of a puck (hit) or after a contact at which
            post-impact states are taken (s); longer than the 20 ms impacts.
        contact_time: duration of a puck–puck impact (s) in the contact model's prior mean
            (the task's contacts last 20 ms).
        stick_inputs: what the stick GP sees of ω: ``"stroke"`` (default), the mallet's
            planned end state and how the executed stroke meets the puck and moves through
            the impact (:meth:`~torchreps.envs.HockeyTargetShooting.mallet_contact`: the arm's own
            dynamics, simulated without the pucks), or ``"plan"``, the planned end state alone
            (:meth:`~torchreps.envs.HockeyTargetShooting.mallet_plan`); see
            :meth:`stick_features`.
        horizon: simulated time of an artificial trajectory after the hit (s).
        rest_speed: a puck slower than this (m/s) has stopped.
        max_slide_points: at most this many sliding transitions train (b) (evenly spread).
        gp_options: keyword arguments of every :class:`~torchreps.models.GPForwardModel`
            (``fresh_restart`` defaults to ``True`` here, see :meth:`fit`).
    """

    needs_info = True

    def __init__(
        self,
        task: HockeyTargetShooting,
        trajectories: int = 20,
        step: float = 0.1,
        release: float = 0.04,
        horizon: float = 6.0,
        rest_speed: float = 0.01,
        max_slide_points: int = 100,
        contact_time: float = 0.02,
        stick_inputs: str = "stroke",
        gp_options: dict[str, Any] | None = None,
    ) -> None:
        if not isinstance(task, HockeyTargetShooting):
            raise TypeError(f"task must be a HockeyTargetShooting, got {type(task).__name__}")
        if int(trajectories) < 1 or not (step > 0 and release > 0 and horizon > step):
            raise ValueError("trajectories >= 1 and step, release > 0, horizon > step needed")
        self.task = task
        self.trajectories = int(trajectories)
        dt = task.shooter.dt
        self.stride = max(1, round(step / dt))
        self.step = self.stride * dt
        self.release_steps = max(1, round(release / dt))
        self.release = self.release_steps * dt
        if not 0 < contact_time < self.release:
            raise ValueError(f"contact_time must be in (0, release), got {contact_time}")
        self.contact_time = float(contact_time)
        if stick_inputs not in ("plan", "stroke"):
            raise ValueError(f"stick_inputs must be 'plan' or 'stroke', got {stick_inputs!r}")
        self.stick_inputs = stick_inputs
        self.restitution = task.shooter.restitution
        self.n_steps = round(horizon / self.step)
        self.rest_speed = float(rest_speed)
        self.max_slide_points = int(max_slide_points)
        self.gp_options = dict(gp_options or {})
        self.radius = task.shooter.ctrl_puck.radius + task.shooter.target_puck.radius
        self.friction = (task.shooter.ctrl_puck.friction, task.shooter.target_puck.friction)
        self.data: dict[str, list[tuple[torch.Tensor, torch.Tensor]]] = {k: [] for k in _NAMES}
        self.gps: dict[str, Any] = {}
        self._fitted_on: dict[str, tuple[torch.Tensor, torch.Tensor]] = {}  # each GP's data
        self._slide_table: tuple[torch.Tensor, ...] | None = None

    def stick_features(self, params: torch.Tensor) -> torch.Tensor:
        """``[x, y, v_x, v_y, τ]`` of the mallet's centre at the movement's end, `n x 5`
        (:meth:`~torchreps.envs.HockeyTargetShooting.mallet_plan`); with ``stick_inputs=
        "stroke"`` also ``[α, v_n, v_t, v_n⁺, Δ_t⁺, φ]``, where and how the executed stroke
        meets the puck, how it moves through the impact and the touch's phase within its
        physics step, `n x 11`
        (:meth:`~torchreps.envs.HockeyTargetShooting.mallet_contact`).

        The plan alone leaves the servos' tracking to the GP, which it learns poorly where it
        matters most: on glancing strokes the mallet passes 7–16 mm beside its planned path
        at the hit. Measured on 140 shots of the initial policy (40 to train, 100 held out,
        seeds 3 / 5), the held-out launch heading error is 2.7 / 3.2 mrad (median) and 26 / 13
        mrad (90th percentile) from the plan, 0.43 / 0.42 and 2.0 / 1.3 mrad with the stroke,
        the speed error 0.79 / 1.02 % and 0.71 / 0.90 %. The stroke's velocity at the touch
        alone predicts the launch speed poorly (5 %: the servos keep pushing through the 20 ms
        impact while the DMP brakes), so the plan stays in, and the stroke's state at the
        impact's end (v_n⁺, Δ_t⁺) and the touch's phase within its physics step (φ) are added.
        On the 100 current-policy samples of 40-episode GPREPS runs (seeds 0, 9, 1, 4, 11, 13;
        the same 40 training episodes, outputs in the launch frame of :meth:`launch_frame`),
        the launch speed's RMS error was 0.79–1.21 % with the touch alone, 0.70–1.08 % with
        (v_n⁺, Δ_t⁺) and 0.31–0.54 % with φ too (the simulator's launch "scatter" of 0.6 % is
        mostly this phase, which the stroke sees), the heading's 0.47–0.89, 0.33–0.57 and
        0.24–0.51 mrad, and the model-vs-real return correlation 0.80 / 0.81 / 0.97 / 0.89 /
        0.93 / 0.91, 0.89 / 0.81 / 0.94 / 0.91 / 0.93 / 0.92 and 0.97 / 0.95 / 0.98 / 0.94 /
        0.97 / 0.98.
        """
        plan = self.task.mallet_plan(params)
        if self.stick_inputs == "plan":
            return plan
        # Strokes outside the joint limits are not simulated (NaN); their return is the
        # task's penalty whatever the GP says, so any finite input does.
        return torch.cat([plan, self.task.mallet_contact(params).nan_to_num(0.0)], -1)

    def predict_launch(
        self,
        features: torch.Tensor,
        generator: torch.Generator | None = None,
        sample_shape: tuple[int, ...] = (),
    ) -> torch.Tensor:
        """The stick model's post-hit control puck state ``[x, y, v_x, v_y]``, `... x n x 4`.

        Without ``generator`` the predictive mean, `n x 4`; with it, draws of the predictive
        distribution (observation noise included), `sample_shape x n x 4`. With
        ``stick_inputs="stroke"`` the GP's outputs are in the launch frame of the stroke's
        line of centres n(α) (:meth:`launch_frame`) and are turned back into the table's.

        Args:
            features: :meth:`stick_features`, `n x d`.
        """
        gp = self.gps["stick"]
        if generator is None:
            out = gp.predict(features, observation_noise=False)[0]
        else:
            out = gp.sample(features, generator, sample_shape)
        return self.launch_frame(features, out, inverse=True)

    def launch_frame(
        self, features: torch.Tensor, state: torch.Tensor, inverse: bool = False
    ) -> torch.Tensor:
        """A post-hit state ``[x, y, v_x, v_y]`` in the frame of the line of centres, `... x 4`.

        A frictionless hit launches the puck along the line of centres n(α) of the mallet and
        the puck at the touch, so in the frame (along n, across it) of ``stick_inputs=
        "stroke"`` the GP learns the launch speed and only the small turn of the heading from
        α (the line turns while the mallet pushes), instead of v_x and v_y that both move
        with α: the position relative to the puck's start and the velocity, along n and
        across it. With the same inputs (:meth:`stick_features` without φ) but these outputs
        in the table's frame, the heading's RMS error on the current policy's 100 samples at 40
        GPREPS episodes was 0.50–1.27 mrad against 0.33–0.57 in this frame, the model-vs-real
        return correlation 0.83 / 0.73 / 0.93 / 0.91 / 0.92 / 0.93 against 0.89 / 0.81 / 0.94
        / 0.91 / 0.93 / 0.92 (seeds 0, 9, 1, 4, 11, 13, the same training episodes). With
        ``stick_inputs="plan"`` there is no α: the state is returned as it is.

        Args:
            features: :meth:`stick_features`, `n x d` (α is column 5).
            state: table-frame states (or with ``inverse``, launch-frame ones), `... x n x 4`.
            inverse: map from the launch frame back to the table's.
        """
        if self.stick_inputs == "plan":
            return state
        alpha = features[:, 5]
        e = torch.stack([alpha.cos(), alpha.sin()], -1)
        start = state.new_tensor(CTRL_START)
        if inverse:
            return torch.cat(
                [_from_frame(state[..., :2], e) + start, _from_frame(state[..., 2:], e)], -1
            )
        return torch.cat([_to_frame(state[..., :2] - start, e), _to_frame(state[..., 2:], e)], -1)

    # ------------------------------------------------------------------ learning

    def add(
        self,
        contexts: torch.Tensor,
        params: torch.Tensor,
        returns: torch.Tensor,
        info: Mapping[str, torch.Tensor] | None,
    ) -> None:
        """Extract the three models' training pairs from valid episodes of ``task.rollout``."""
        if info is None:
            raise ValueError("info: HockeyForwardModels learn from task.rollout()'s info")
        ok = info["valid"].cpu()
        if not bool(ok.any()):
            return
        cpu = {
            k: info[k][ok].to("cpu", torch.float64)
            for k in ("ctrl_path", "target_path", "ctrl_vel", "target_vel")
        }
        features = self.stick_features(params[ok])
        n, t = cpu["ctrl_path"].shape[:2]
        rows = torch.arange(n)
        ctrl = torch.cat([cpu["ctrl_path"], cpu["ctrl_vel"]], -1)  # n x T x 4
        target = torch.cat([cpu["target_path"], cpu["target_vel"]], -1)

        moved = ctrl[..., 2:].norm(dim=-1) > 1e-2
        hit = torch.where(moved.any(1), moved.to(torch.int8).argmax(1), 0)
        post = (hit + self.release_steps).clamp(max=t - 1)
        self.data["stick"].append((features, ctrl[rows, post]))

        gap = (ctrl[..., :2] - target[..., :2]).norm(dim=-1) - self.radius
        touched = gap < 1e-3
        has_contact = touched.any(1)
        first = torch.where(has_contact, touched.to(torch.int8).argmax(1), t - 1)
        after = (first + self.release_steps).clamp(max=t - 1)
        if bool(has_contact.any()):
            c = has_contact.nonzero().flatten()
            before = (first[c] - 1).clamp(min=0)
            dt = self.task.shooter.dt
            # The touch, between the frames `before` and `first` (free sliding until then).
            pos, incoming, b = ctrl[c, before, :2], ctrl[c, before, 2:], target[c, before, :2]
            frac = _first_approach(pos, pos + dt * incoming, b, self.radius)
            frac = torch.where(frac.isfinite(), frac, torch.ones_like(frac))
            touch = pos + (frac * dt)[:, None] * incoming
            normal = _unit(b - touch)
            speed = incoming.norm(dim=-1, keepdim=True)
            x = _to_frame(incoming, normal)[:, 1:] / speed  # sine of the angle of incidence
            # States `release` s after the touch (the frame `after` is up to one step later).
            late = ((after[c] - before - frac) * dt - self.release)[:, None]
            end_c, end_t = ctrl[c, after[c]], target[c, after[c]]
            moved_c = end_c[:, :2] - late * end_c[:, 2:] - touch
            moved_t = end_t[:, :2] - late * end_t[:, 2:] - b
            y = torch.cat(
                [
                    _to_frame(end_c[:, 2:], normal),
                    _to_frame(end_t[:, 2:], normal),
                    _to_frame(moved_c, normal),
                    _to_frame(moved_t, normal),
                ],
                -1,
            )
            self.data["contact"].append((x, y / speed))

        # Free slides: the control puck from its release to shortly before the contact, the
        # target puck from the end of the contact on (both on the grid of the step).
        k = torch.arange(0, t - self.stride, self.stride)
        start = k[None, :].expand(n, -1)
        free_ctrl = (start >= post[:, None]) & (start + self.stride < first[:, None] - 1)
        free_target = has_contact[:, None] & (start >= after[:, None])
        xs, ys = [], []
        for path, free in ((ctrl, free_ctrl), (target, free_target)):
            now, later = path[:, k], path[:, k + self.stride]
            keep = free & (now[..., 2:].norm(dim=-1) > self.rest_speed)
            now, change = now[keep], (later - now)[keep]
            heading = _unit(now[:, 2:])
            xs.append(now[:, 2:].norm(dim=-1, keepdim=True))
            ys.append(
                torch.cat(
                    [_to_frame(change[:, :2], heading), _to_frame(change[:, 2:], heading)], -1
                )
            )
        self.data["slide"].append((torch.cat(xs), torch.cat(ys)))

    def _training_set(self, name: str) -> tuple[torch.Tensor, torch.Tensor] | None:
        parts = self.data[name]
        if not parts:
            return None
        x = torch.cat([p[0] for p in parts])
        y = torch.cat([p[1] for p in parts])
        if name == "slide" and x.shape[0] > self.max_slide_points:
            pick = torch.linspace(0, x.shape[0] - 1, self.max_slide_points).round().long()
            x, y = x[pick], y[pick]
        return (x, y) if x.shape[0] >= 3 else None

    def fit(self) -> None:
        """Refit each GP that has at least 3 training pairs; the contact GP on the residuals
        from :meth:`contact_prior`. A GP whose training set is the one it was last fitted on
        (no new contact, say) is left as it is.

        Every refit runs twice, warm-started from the last fit and from the default
        hyperparameters, and keeps the lower negative log marginal likelihood (with the log
        priors): the GPs' ``fresh_restart``, on unless ``gp_options`` turns it off. Warm
        starts alone got stuck: a GP whose noise had reached its lower bound
        (10⁻⁵, standardised) on the first 20 episodes kept it there, its refits stopping after
        0–1 iterations, so the stick GP interpolated the simulator's launch scatter and the
        contact GP its impact-phase noise (lengthscales of 0.04, standardised). In 40-episode
        GPREPS runs (seeds 0, 2, 4, 9) a fresh fit on the same data was more likely for the
        stick GP on all four (negative log likelihood per point −0.43 → −0.74, 0.83 → −0.03,
        −0.26 → −0.29, 0.15 → −0.37) and for the contact GP on three; refitted afresh, the
        stick GPs of seeds 0–9 missed the launch speed of 100 samples of the current policy
        by a median 0.68 % instead of 0.93 % (mean over the seeds; the simulator's launch
        scatter is 0.6 %), and the model chain's median d_T error on contacts fell from 4.0
        to 3.0 cm.
        """

        for name in _NAMES:
            data = self._training_set(name)
            if data is None:
                continue
            last = self._fitted_on.get(name)
            if name in self.gps and last is not None and _same(last, data):
                continue
            self._fitted_on[name] = data
            prior = {"contact": self.contact_prior, "slide": self.slide_prior}.get(name)
            if prior is not None:  # the GP learns the residual from the prior mean
                data = (data[0], data[1] - prior(data[0]))
            if name == "slide":
                data = (data[0], data[1][:, _ALONG])
            if name == "stick":
                data = (data[0], self.launch_frame(*data))
            gp = self.gps.get(name)
            if gp is None:
                gp = self.gps[name] = GPForwardModel(**({"fresh_restart": True} | self.gp_options))
            gp.fit(*data)
            if name == "slide":
                self._tabulate_slide()

    def _tabulate_slide(self) -> None:
        """Tabulate the sliding GP's predictive mean and variance on a grid of speeds.

        Its input is one number, so linear interpolation on ``_SLIDE_GRID`` points up to
        twice the fastest training speed reproduces the GP to well under its noise, at a small
        fraction of the cost of a GP prediction for every one of the M · L trajectories at every
        step (faster pucks are predicted by the GP itself).
        """
        if "slide" not in self.gps:
            self._slide_table = None
            return
        gp = self.gps["slide"]
        top = 2.0 * float(gp.train_X.max())
        speeds = torch.linspace(0.0, top, _SLIDE_GRID, dtype=torch.float64)[:, None]
        self._slide_table = (speeds[:, 0], *gp.predict(speeds))

    def slide_prior(self, speed: torch.Tensor) -> torch.Tensor:
        """The sliding model's prior mean: Coulomb friction over one step, `n x 4`.

        For speeds v (`n x 1`), along and across the motion: the displacement
        ``(v t − μ g t² / 2, 0)`` and the velocity change ``(−μ g t, 0)``, t = min(step, v / (μ g))
        (the puck stops within the step when slower than μ g · step).
        """
        decel = self.friction[0] * hc.GRAVITY
        v = speed[:, 0]
        t = (v / decel).clamp(max=self.step)
        zero = torch.zeros_like(v)
        return torch.stack([v * t - 0.5 * decel * t.square(), zero, -decel * t, zero], -1)

    def contact_prior(self, sine: torch.Tensor) -> torch.Tensor:
        """The contact model's prior mean: a frictionless impact of equal masses, `n x 8`.

        For the sine of the angle of incidence θ (`n x 1`) and unit incoming speed, in the
        contact frame (along the normal n, across it): the velocities after the impact, the
        control puck's ``((1 − e)/2 cos θ, sin θ)`` and the target's ``((1 + e)/2 cos θ, 0)``,
        then their displacements ``release`` s after the touch, with the impulse acting at the
        middle of an impact of ``contact_time`` s: the control puck moves at its incoming
        velocity until then, both at their outgoing ones afterwards.

        The outcome per unit speed is not quite the same at every incoming speed u, and the GP,
        whose input is the sine alone, averages over u. The table's friction takes a fixed
        speed over the window (μ g · 30 ms = 0.015 m/s from the target), and above about 0.9 m/s
        a second loss grows with u: in the real contacts of 100 samples of 40-episode GPREPS
        policies (seeds 0–9, 981 contacts) the target's speed along n fell short of the
        frictionless law by 0.072 / 0.032 / 0.025 / 0.022 / 0.019 of u at u = 0.1–0.3 /
        0.3–0.5 / 0.5–0.7 / 0.7–0.9 / 0.9–1.1 m/s (with 0.094 sin² θ taken out; the friction
        alone: 0.075 / 0.035 / 0.024 / 0.018 / 0.015), in the test's contact shots by 0.024 /
        0.028 / 0.033 at 1.0 / 1.25 / 1.6 m/s (friction 0.015 / 0.012 / 0.009). So fast
        head-on shots (d_T > 0.7 m) come out short, from the real state 50 ms before the touch
        by 0.2–3.5 cm (mean 1.5 cm, seeds 0–9). The friction in this prior mean (both pucks
        slowed by μ g from the touch) overcorrected them: +2.5 to +3.3 cm on the four seeds run
        with it (GPREPS seeds 0, 2, 10, 11), the high-speed loss then left to a GP that cannot
        see u, and a worse median miss than without it on three; the incoming speed as a
        second GP input did not do better: on 60 held-out contact shots after 40 training ones
        (seeds 0–2) the median d_T error from the real pre-contact state went 1.04 / 0.89 /
        0.61 → 0.77 / 0.71 / 0.73 cm, but on the long shots (d_T > 0.7 m) 1.64 / 1.32 / 1.45 →
        1.99 / 1.65 / 1.60 cm.
        """
        sine = sine[:, 0]
        cosine = (1.0 - sine.square()).clamp(min=0.0).sqrt()
        e, half = self.restitution, 0.5 * self.contact_time
        zero = torch.zeros_like(sine)
        v_c = torch.stack([0.5 * (1 - e) * cosine, sine], -1)
        v_t = torch.stack([0.5 * (1 + e) * cosine, zero], -1)
        incoming = torch.stack([cosine, sine], -1)
        moved_c = half * incoming + (self.release - half) * v_c
        moved_t = (self.release - half) * v_t
        return torch.cat([v_c, v_t, moved_c, moved_t], -1)

    def contact_outcome(
        self, sine: torch.Tensor, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """Prior mean plus the residual GP (its mean without ``generator``, a draw with it);
        `n x 8` in the layout of :meth:`contact_prior`."""
        out = self.contact_prior(sine)
        if "contact" in self.gps:
            gp = self.gps["contact"]
            out = out + (
                gp.sample(sine, generator=generator)
                if generator is not None
                else gp.predict(sine, observation_noise=False)[0]
            )
        return out

    # ------------------------------------------------------------------ prediction

    def expected_returns(
        self, contexts: torch.Tensor, params: torch.Tensor, generator: torch.Generator
    ) -> torch.Tensor:
        """Mean return of L model trajectories per pair (exact penalty outside the limits)."""
        if "stick" not in self.gps or "slide" not in self.gps:
            raise RuntimeError("HockeyForwardModels need training data first (add, then fit)")
        contexts = contexts.to("cpu", torch.float64)
        params = params.to("cpu", torch.float64)
        m, L = params.shape[0], self.trajectories
        b = contexts[:, :2].repeat_interleave(L, 0)
        d_star = contexts[:, 2].repeat_interleave(L, 0)
        # one posterior per pair, L draws from it (`L x m x 4` → pair-major `m·L x 4`)
        draws = self.predict_launch(self.stick_features(params), generator, (L,))
        ctrl = draws.transpose(0, 1).reshape(m * L, -1)
        min_dist, target_rest = self.simulate(ctrl, b, generator)
        travel = (target_rest - b).norm(dim=-1)
        excess = self.task.limit_excess(params)[:, None]  # per pair, broadcast over the L draws
        valid = excess <= self.task.shooter.executor.limit_tol
        returns = self.task.reward(
            min_dist.view(m, L), travel.view(m, L), d_star.view(m, L), valid, excess
        )
        return returns.mean(1)

    def simulate(
        self, ctrl: torch.Tensor, b: torch.Tensor, generator: torch.Generator
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Roll the sliding and contact models out from post-hit control puck states.

        Args:
            ctrl: control puck states ``[x, y, v_x, v_y]``, `n x 4`. b: resting target
                positions, `n x 2`.

        Returns:
            ``(min_distance, target_rest)``: closest approach of the control puck to b (m), `n`,
            and where the target puck stops, `n x 2`.
        """
        n = ctrl.shape[0]
        target = torch.cat([b, torch.zeros_like(b)], -1)
        hit = torch.zeros(n, dtype=torch.bool)  # the target has been hit
        min_dist = (ctrl[:, :2] - b).norm(dim=-1)
        for _ in range(self.n_steps):
            moving_c = ctrl[:, 2:].norm(dim=-1) > self.rest_speed
            moving_t = hit & (target[:, 2:].norm(dim=-1) > self.rest_speed)
            if not bool(moving_c.any() | moving_t.any()):
                break
            new_ctrl, new_target = ctrl.clone(), target.clone()
            new_ctrl[moving_c] = ctrl[moving_c] + self._slide(ctrl[moving_c], generator)
            new_target[moving_t] = target[moving_t] + self._slide(target[moving_t], generator)
            frac = _first_approach(ctrl[:, :2], new_ctrl[:, :2], b, self.radius)
            contact = moving_c & ~hit & (frac <= 1.0)
            seg_end = torch.where(
                contact[:, None],
                ctrl[:, :2] + frac.clamp(max=1.0)[:, None] * (new_ctrl[:, :2] - ctrl[:, :2]),
                new_ctrl[:, :2],
            )
            closest = hc.closest_approach(ctrl[:, :2], seg_end, b)
            min_dist = torch.where(moving_c, torch.minimum(min_dist, closest), min_dist)
            if bool(contact.any()):
                idx = contact.nonzero().flatten()
                f = frac[idx, None]
                at = ctrl[idx] + f * (new_ctrl[idx] - ctrl[idx])  # state at the contact
                normal = _unit(b[idx] - at[:, :2])
                speed = at[:, 2:].norm(dim=-1, keepdim=True)
                sine = _to_frame(at[:, 2:], normal)[:, 1:] / speed
                out = speed * self.contact_outcome(sine, generator)  # `release` s later
                new_ctrl[idx] = torch.cat(
                    [at[:, :2] + _from_frame(out[:, 4:6], normal), _from_frame(out[:, :2], normal)],
                    -1,
                )
                new_target[idx] = torch.cat(
                    [b[idx] + _from_frame(out[:, 6:8], normal), _from_frame(out[:, 2:4], normal)],
                    -1,
                )
                hit[idx] = True
            ctrl, target = new_ctrl, new_target
        # Whatever still moves slides on to its Coulomb rest point along a straight line.
        ctrl_rest = hc.rest_position(ctrl[:, :2], ctrl[:, 2:], self.friction[0])
        untouched = ~hit
        tail = hc.closest_approach(ctrl[:, :2], ctrl_rest, b)
        min_dist = torch.where(untouched, torch.minimum(min_dist, tail), min_dist)
        rest = hc.rest_position(target[:, :2], target[:, 2:], self.friction[1])
        return min_dist, torch.where(hit[:, None], rest, b)

    def _slide(self, state: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        """A sampled change of ``[x, y, v_x, v_y]`` over one step, `n x 4`."""
        if state.shape[0] == 0:
            return state.new_zeros(0, 4)
        heading = _unit(state[:, 2:])
        speed = state[:, 2:].norm(dim=-1, keepdim=True)
        out = self.slide_prior(speed)
        grid, mean, var = self._slide_table
        step = grid[1] - grid[0]
        pos = (speed[:, 0] / step).clamp(max=grid.numel() - 1 - 1e-9)
        low = pos.floor().long()
        frac = (pos - low)[:, None]
        mu = (1 - frac) * mean[low] + frac * mean[low + 1]
        sd = ((1 - frac) * var[low] + frac * var[low + 1]).sqrt()
        beyond = speed[:, 0] > grid[-1]
        if bool(beyond.any()):
            mu[beyond], v = self.gps["slide"].predict(speed[beyond])
            sd[beyond] = v.sqrt()
        eps = torch.randn(mu.shape, generator=generator, dtype=mu.dtype)
        out[:, _ALONG] += mu + sd * eps  # a draw of the GP's predictive distribution
        return torch.cat([_from_frame(out[:, :2], heading), _from_frame(out[:, 2:], heading)], -1)

    # ------------------------------------------------------------------ state

    def state_dict(self) -> dict[str, Any]:
        return {
            "data": {k: [list(p) for p in v] for k, v in self.data.items()},
            "gps": {k: gp.to_checkpoint() for k, gp in self.gps.items()},
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:

        self.data = {k: [tuple(p) for p in v] for k, v in state["data"].items()}
        self.gps = {k: GPForwardModel.from_checkpoint(b) for k, b in state["gps"].items()}
        for name, blob in state["gps"].items():  # saved before the option existed: it was on
            if "fresh_restart" not in blob["config"]:
                self.gps[name].fresh_restart = True
        self._fitted_on = {}  # the next fit refits every GP
        self._tabulate_slide()


def _same(a: tuple[torch.Tensor, ...], b: tuple[torch.Tensor, ...]) -> bool:
    return all(x.shape == y.shape and torch.equal(x, y) for x, y in zip(a, b, strict=True))


def _unit(v: torch.Tensor) -> torch.Tensor:
    return v / v.norm(dim=-1, keepdim=True)


def _to_frame(v: torch.Tensor, e: torch.Tensor) -> torch.Tensor:
    """Components of 2-D vectors ``v`` along unit vectors ``e`` and along ``e`` turned by +90°."""
    return torch.stack([(v * e).sum(-1), e[..., 0] * v[..., 1] - e[..., 1] * v[..., 0]], -1)


def _from_frame(c: torch.Tensor, e: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`_to_frame`."""
    perp = torch.stack([-e[..., 1], e[..., 0]], -1)
    return c[..., :1] * e + c[..., 1:] * perp


def _first_approach(
    start: torch.Tensor, end: torch.Tensor, point: torch.Tensor, radius: float
) -> torch.Tensor:
    """Smallest f ∈ [0, 1] with ‖start + f (end − start) − point‖ = radius, else inf; `n`."""
    d = end - start
    w = start - point
    a = (d * d).sum(-1)
    bq = 2.0 * (d * w).sum(-1)
    c = (w * w).sum(-1) - radius**2
    disc = bq * bq - 4.0 * a * c
    root = (-bq - disc.clamp(min=0.0).sqrt()) / (2.0 * a.clamp(min=1e-300))
    inside = c <= 0.0  # already within reach: contact at the start of the segment
    hit = (disc >= 0.0) & (root >= 0.0) & (root <= 1.0) & (a > 0)
    inf = torch.full_like(a, float("inf"))
    return torch.where(inside, torch.zeros_like(a), torch.where(hit, root, inf))
