"""Dynamic model of the Flexarm: a planar two-link arm with a flexible forearm.

The generalized coordinates are ``q = (theta1, theta2, delta_1 .. delta_n)``: the two joint
angles (rad) and the amplitudes of the forearm's assumed modes (kg^1/2 m, unit modal mass).
The model is the paper's (2),

    M(q) qdd + c(q, qd) + K q + D qd = G u + tau_ext,

with the mass matrix of the structure (11): ``M_deltadelta = I`` and ``M_theta2,delta = 0``,
which follows from the *unconstrained* (pinned-with-hub) modes of the forearm.

Every algorithm is a method named after what it computes and accepts batched inputs:
``q`` and ``qd`` may have any leading shape ``(..., 2 + n)``, and results carry the same
leading shape. Units: rad, rad/s, m, kg, N m, s.

Two ways to get a model:

* ``FlexarmModel()`` is the published Flexarm of De Luca et al. (CDC 1990) as used by the
  paper: lumped constants J1t, J2t, h1, h2, h3, mode frequencies, phi'(0), phi(l2). The
  lumped set has no mode shapes along the beam, which points *inside* the forearm need
  (contacts, drawing); for those the preset uses the shapes of a uniform beam fitted to the
  published constants, scaled so that they end exactly on the published phi_i(l2).
* ``FlexarmModel.from_beam(...)`` derives every constant from a physical forearm (density,
  bending stiffness, hub and payload) by solving the beam eigenproblem for any number of
  modes, and can keep the ``1/2 (th1d + th2d)^2 int rho w^2`` kinetic energy term of the
  exact kinematics that the published model drops.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from flexarm_gym.dynamics.beam import MAX_MODES, BeamModes, solve_beam_modes
from flexarm_gym.validation import (
    boolean,
    nonnegative_number,
    number_in_range,
    positive_number,
    real_number,
    real_tuple,
)

#: Uniform beam that reproduces the published Flexarm constants (docs/design.md, section 1).
PUBLISHED_BEAM_FIT = {"rho": 2.637, "EI": 2.443, "length": 0.7, "hub_inertia": 1.28e-3}

#: Inertia about joint 1 of link 1 and what it carries, forearm excluded (kg m^2). Chosen so
#: that ``from_beam`` with the published beam fit gives the published J1t = 0.447 kg m^2.
DEFAULT_LINK1_INERTIA = 0.447 - PUBLISHED_BEAM_FIT["rho"] * 0.7 * 0.3**2


#: Longest link of a beam model (m): a planar arm a kilometre long is no lab arm, and its
#: beam constants (rho l2^3) overflow long before 1e100 m.
MAX_LINK_LENGTH = 1e3

#: Largest tip payload or hub, relative to the forearm's own mass (rho l2) or inertia
#: (rho l2^3): a million times the forearm is a massless spring under a load, the model's
#: modes no longer change (measured: omega within 1e-6 from 1e6 to 1e8), and far beyond
#: (1e307) the eigenproblem's series overflow.
MAX_LOAD_RATIO = 1e6

#: Damping ratio of the modes :meth:`FlexarmModel.with_modes` adds: the published value of
#: every mode but the first (as :meth:`FlexarmModel.from_beam` gives them).
HIGHER_MODE_DAMPING = 0.03


@functools.lru_cache(maxsize=8)
def _beam_fit(n_modes: int) -> BeamModes:
    return solve_beam_modes(**PUBLISHED_BEAM_FIT, n_modes=n_modes)


def _published_beam() -> BeamModes:
    return _beam_fit(2)


@dataclass(frozen=True)
class FlexarmModel:
    """Constants of the Flexarm model; the defaults are the published two-mode Flexarm.

    Attributes:
        l1: Length of the rigid upper link (m).
        l2: Length of the flexible forearm (m).
        J1t: Total inertia about joint 1 with the forearm at theta2 = pi/2 removed, i.e. the
            constant part of M11 - M22 - 2 h3 cos(theta2) (kg m^2).
        J2t: Total inertia of the forearm about joint 2 (kg m^2).
        h3: Rigid coupling between the links (kg m^2).
        h: Coupling of theta1 with each mode, h_i (kg^1/2 m).
        omega: Angular frequencies of the unconstrained modes (rad/s).
        zeta: Modal damping ratios.
        phi0p: Mode slopes at the hub, phi_i'(0) (kg^-1/2 m^-1).
        phil: Mode shapes at the tip, phi_i(l2) (kg^-1/2).
        joint_damping: Viscous friction at the joints (N m s/rad); the paper neglects it.
        exact_kinetic_energy: Keep the ``1/2 (th1d+th2d)^2 delta^T N delta`` kinetic energy term
            of the exact kinematics (needs ``beam``); the published model drops it.
        beam: Mode shapes along the forearm (used for interior points, and for N).
    """

    l1: float = 0.3
    l2: float = 0.7
    J1t: float = 0.447
    J2t: float = 0.303
    h3: float = 0.195
    h: tuple[float, ...] = (0.336, 0.126)
    omega: tuple[float, ...] = (2 * np.pi * 4.716, 2 * np.pi * 14.395)
    zeta: tuple[float, ...] = (0.07, 0.03)
    phi0p: tuple[float, ...] = (5.74, 11.64)
    phil: tuple[float, ...] = (-1.446, 1.369)
    joint_damping: tuple[float, float] = (0.0, 0.0)
    exact_kinetic_energy: bool = False
    beam: BeamModes | None = field(default_factory=_published_beam, compare=False, repr=False)
    #: Refuse constants whose M(q) is not positive definite (False only for a drawn plant:
    #: a random model error may make it so, and its episode diverges and terminates).
    check_definite: bool = field(default=True, compare=False, repr=False)

    def __post_init__(self) -> None:
        for name in ("l1", "l2", "J1t", "J2t"):
            value = positive_number(f"FlexarmModel.{name}", getattr(self, name))
            object.__setattr__(self, name, value)
        object.__setattr__(self, "h3", real_number("FlexarmModel.h3", self.h3))
        per_mode = {
            name: real_tuple(f"FlexarmModel.{name}", getattr(self, name))
            for name in ("h", "omega", "zeta", "phi0p", "phil")
        }
        counts = {name: len(value) for name, value in per_mode.items()}
        n = counts["omega"]
        if n < 1:
            raise ValueError("FlexarmModel needs at least one mode")
        odd = [name for name, count in counts.items() if count != n]
        if odd:
            # Which one is off is the user's to say: every count is named.
            raise ValueError(
                f"FlexarmModel.{odd[0]} must have {n} entries (one per mode of omega), got "
                f"{counts[odd[0]]}: {getattr(self, odd[0])!r} (entries: {counts})"
            )
        for name, value in per_mode.items():
            object.__setattr__(self, name, value)
        object.__setattr__(
            self, "joint_damping", real_tuple("FlexarmModel.joint_damping", self.joint_damping, 2)
        )
        if min(self.omega) <= 0:
            raise ValueError(f"FlexarmModel.omega must be positive, got {self.omega}")
        if min(self.zeta) < 0 or min(self.joint_damping) < 0:
            raise ValueError(
                f"FlexarmModel damping must be >= 0, got zeta={self.zeta}, "
                f"joint_damping={self.joint_damping}"
            )
        if self.beam is not None and not isinstance(self.beam, BeamModes):
            raise ValueError(
                f"FlexarmModel.beam must be BeamModes or None, got {type(self.beam).__name__}: "
                f"{self.beam!r}"
            )
        self._check_constants_finite()
        if self.beam is not None and self.beam.n_modes < n:
            raise ValueError(f"FlexarmModel.beam has {self.beam.n_modes} modes, the model {n}")
        # bool("no") is True: a string must not switch the term on.
        boolean("FlexarmModel.exact_kinetic_energy", self.exact_kinetic_energy)
        if self.exact_kinetic_energy and self.beam is None:
            raise ValueError("FlexarmModel.exact_kinetic_energy needs beam mode shapes")
        object.__setattr__(self, "exact_kinetic_energy", bool(self.exact_kinetic_energy))
        if self.check_definite:
            self._check_positive_definite()
        self._cache_arrays()

    def _check_constants_finite(self) -> None:
        """Refuse constants whose products the dynamics form overflow (e.g. omega^2, h^2)."""
        with np.errstate(over="ignore", invalid="ignore"):
            derived = self._derived_constants()
        for name, value in derived.items():
            if not np.all(np.isfinite(value)):
                raise ValueError(f"FlexarmModel: {name} is not finite ({value!r}): a constant "
                                 "is out of range")  # fmt: skip

    def _derived_constants(self) -> dict[str, Any]:
        return {
            "omega^2": np.square(self.omega),
            "2 zeta omega": 2 * np.array(self.zeta) * np.array(self.omega),
            "|h|^2": [float(np.dot(self.h, self.h))],
            "J1t + J2t + 2 h3": [self.J1t + self.J2t + 2 * abs(self.h3)],
            "h3^2": [self.h3**2] if abs(self.h3) < 1e150 else [np.inf],
            "phi_l / l2": np.array(self.phil) / self.l2,
        }

    def coupling_margin(self) -> float:
        """How large the modal coupling ``H = h . delta`` may be with M(q) positive definite.

        With the Schur complement of M's identity block of the modes, M(q) is positive
        definite exactly when ``a (J1t - |h|^2 cos^2 theta2) > (h3 cos theta2 - H sin
        theta2)^2``, ``a = J2t + delta^T N delta >= J2t``. Over every theta2 the right side is
        at most ``h3^2 + H^2`` and the bracket at least ``J1t - |h|^2``, so M(q) is positive
        definite at every theta2 for every delta with ``|H| <`` this margin,
        ``sqrt(J2t (J1t - |h|^2) - h3^2)``; at delta = 0 the condition is exact (the worst
        theta2 is 0 or pi). NaN when even the undeflected arm's M(q) is not definite.
        """
        slack = self.J2t * (self.J1t - float(np.dot(self.h, self.h))) - self.h3**2
        return float(np.sqrt(slack)) if self.J1t > np.dot(self.h, self.h) and slack > 0 else np.nan

    def _check_positive_definite(self) -> None:
        """Refuse constants whose mass matrix is not positive definite in the rigid pose."""
        if not np.isfinite(self.coupling_margin()):
            hh = float(np.dot(self.h, self.h))
            raise ValueError(
                "FlexarmModel: the mass matrix M(q) is not positive definite at theta2 = 0 "
                f"(needs J1t > |h|^2 and J2t (J1t - |h|^2) > h3^2; J1t={self.J1t!r}, "
                f"J2t={self.J2t!r}, h3={self.h3!r}, |h|^2={hh!r})"
            )

    def _cache_arrays(self) -> None:
        # Derived arrays, set once: a frozen dataclass cannot hold them as fields because
        # numpy arrays do not compare or hash.
        n = self.n_modes
        nq = 2 + n
        h = np.array(self.h)
        stiffness = np.zeros((nq, nq))
        stiffness[2:, 2:] = np.diag(np.square(self.omega))
        damping = np.zeros((nq, nq))
        damping[0, 0], damping[1, 1] = self.joint_damping
        damping[2:, 2:] = np.diag(2 * np.array(self.zeta) * np.array(self.omega))
        gain = np.zeros((nq, 2))
        gain[0, 0] = gain[1, 1] = 1.0
        gain[2:, 1] = self.phi0p
        if self.beam is not None:
            # Scale factors that make the beam shapes end on the model's phi_i(l2): exactly 1
            # for a model made by from_beam, within 0.6 % for the published preset.
            shape_scale = np.array(self.phil) / self.beam.tip_shape[:n]
            deflection_mass = self.beam.deflection_mass_matrix()[:n, :n]
        else:
            shape_scale = None
            deflection_mass = np.zeros((n, n))
        if not self.exact_kinetic_energy:
            deflection_mass = np.zeros((n, n))
        for name, value in (
            ("_h", h),
            ("_K", stiffness),
            ("_D", damping),
            ("_G", gain),
            ("_shape_scale", shape_scale),
            ("_N", deflection_mass),
            ("_tip_output", np.array(self.phil) / self.l2 - np.array(self.phi0p)),
        ):
            if isinstance(value, np.ndarray):
                value.setflags(write=False)
            object.__setattr__(self, name, value)

    # ------------------------------------------------------------------ construction

    @classmethod
    def from_beam(
        cls,
        rho: float = PUBLISHED_BEAM_FIT["rho"],
        EI: float = PUBLISHED_BEAM_FIT["EI"],
        hub_inertia: float = PUBLISHED_BEAM_FIT["hub_inertia"],
        payload_mass: float = 0.0,
        payload_inertia: float = 0.0,
        l1: float = 0.3,
        l2: float = PUBLISHED_BEAM_FIT["length"],
        link1_inertia: float = DEFAULT_LINK1_INERTIA,
        n_modes: int = 2,
        zeta: tuple[float, ...] | None = None,
        joint_damping: tuple[float, float] = (0.0, 0.0),
        exact_kinetic_energy: bool = False,
    ) -> FlexarmModel:
        """Build the model of a physical forearm from the pinned-hub beam eigenproblem.

        Args:
            rho: Linear density of the forearm (kg/m).
            EI: Bending stiffness of the forearm (N m^2).
            hub_inertia: Inertia of the hub at joint 2 that rotates with the forearm root
                (kg m^2).
            payload_mass: Tip payload mass (kg).
            payload_inertia: Tip payload inertia about its centre (kg m^2).
            l1: Length of the rigid upper link (m).
            l2: Length of the forearm (m).
            link1_inertia: Inertia about joint 1 of link 1 and everything it carries (motor 2
                included), forearm excluded (kg m^2). The forearm's own ``m2 l1^2`` is added.
            n_modes: Number of assumed modes.
            zeta: Modal damping ratios; default 0.07 for mode 1 and 0.03 for the others (the
                published values).
            joint_damping: Viscous joint friction (N m s/rad).
            exact_kinetic_energy: Keep the delta^2 kinetic energy term of exact kinematics.

        Returns:
            The model, with ``beam`` holding the mode shapes.
        """
        boolean("from_beam: exact_kinetic_energy", exact_kinetic_energy)
        l1 = number_in_range("from_beam: l1", l1, 0.0, MAX_LINK_LENGTH, open_low=True)
        # Named as the caller wrote it (the beam solver calls the forearm's length "length").
        l2 = number_in_range("from_beam: l2", l2, 0.0, MAX_LINK_LENGTH, open_low=True)
        rho = positive_number("from_beam: rho", rho)
        for name, load, own in (
            ("payload_mass", payload_mass, rho * l2),
            ("hub_inertia", hub_inertia, rho * l2**3),
            ("payload_inertia", payload_inertia, rho * l2**3),
        ):
            load = nonnegative_number(f"from_beam: {name}", load)
            if not load <= MAX_LOAD_RATIO * own:
                raise ValueError(
                    f"from_beam: {name}={load!r} is more than {MAX_LOAD_RATIO:g} times the "
                    f"forearm's own (from rho={rho!r}, l2={l2!r}): MAX_LOAD_RATIO"
                )
        link1_inertia = nonnegative_number("from_beam: link1_inertia", link1_inertia)
        try:
            beam = solve_beam_modes(
                rho=rho,
                EI=EI,
                length=l2,
                hub_inertia=hub_inertia,
                payload_mass=payload_mass,
                payload_inertia=payload_inertia,
                n_modes=n_modes,
            )
        except (ZeroDivisionError, OverflowError, FloatingPointError) as err:
            raise ValueError(
                f"from_beam: the beam eigenproblem fails ({err}) for rho={rho!r}, EI={EI!r}, "
                f"l2={l2!r}: a constant is out of range"
            ) from None
        if zeta is None:
            zeta = (0.07,) + (HIGHER_MODE_DAMPING,) * (n_modes - 1)
        # numpy floats: an overflow gives inf (refused by name below), not an OverflowError.
        rho, l1, l2 = np.float64(rho), np.float64(l1), np.float64(l2)
        forearm_mass = rho * l2 + payload_mass
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            derived = {
                "J1t": link1_inertia + forearm_mass * l1**2,
                "J2t": rho * l2**3 / 3 + payload_mass * l2**2 + payload_inertia + hub_inertia,
                "h3": l1 * (rho * l2**2 / 2 + payload_mass * l2),
                "h": l1 * beam.mass_moments(),
            }
        for name, value in derived.items():
            if not np.all(np.isfinite(value)):
                raise ValueError(
                    f"from_beam: the derived {name} is not finite for rho={float(rho)!r}, "
                    f"l1={float(l1)!r}, l2={float(l2)!r}: a constant is out of range"
                )
        try:
            return cls(
                l1=float(l1),
                l2=float(l2),
                J1t=float(derived["J1t"]),
                J2t=float(derived["J2t"]),
                h3=float(derived["h3"]),
                h=tuple(derived["h"]),
                omega=tuple(beam.omega),
                zeta=zeta,
                phi0p=tuple(beam.slope_at_hub),
                phil=tuple(beam.tip_shape),
                joint_damping=joint_damping,
                exact_kinetic_energy=exact_kinetic_energy,
                beam=beam,
            )
        except ValueError as err:
            # The model's own check names its constants; say which beam inputs made them.
            raise ValueError(
                f"from_beam: {err} (from rho={float(rho)!r}, EI={EI!r}, l1={float(l1)!r}, "
                f"l2={float(l2)!r}, payload_mass={payload_mass!r})"
            ) from None

    def with_modes(self, n_modes: int) -> FlexarmModel:
        """The same forearm with ``n_modes`` assumed modes: this model's, then its beam's next.

        What a true plant with more modes than a controller's model is: the model's own
        constants are kept as they are (its modes 1..n included, so the model is exactly the
        truncation of the result to its first n modes), and modes n+1 .. ``n_modes`` come
        from the same beam eigenproblem as the model's mode shapes (:attr:`beam`): their
        frequencies, slopes phi_i'(0), tip values phi_i(l2), couplings ``h_i = l1 int rho
        phi_i`` (as :meth:`from_beam` derives them) and the damping ratio 0.03 that
        :meth:`from_beam` gives every mode but the first. The eigenfunctions of the beam do
        not depend on how many are kept (each is an exact solution, not a Ritz
        approximation), so the model's n modes are the first n of the result, the same shapes:
        its first 2 + n coordinates mean what the model's mean, and an observer or monitor
        with the model reads them. The published preset keeps its published constants for
        its two modes (the fitted beam's shapes scaled to its phi_i(l2), as
        :meth:`mode_shapes`), and gets the fitted beam's higher modes as the beam gives them:
        its published h_1, h_2 are l2 / l1 times the fitted beam's (a discrepancy of the
        source, see the model guide), which says nothing of modes the source does not have,
        so their couplings are the physics' own.

        Args:
            n_modes: The modes of the result, at least this model's.

        Returns:
            The model with ``n_modes`` modes (this model itself when ``n_modes`` is its own).

        Raises:
            ValueError: If ``n_modes`` is not an integer in [n, MAX_MODES], the model has no
                beam to take the higher modes from, or the result's mass matrix is not
                positive definite; the message names ``n_modes``.
        """
        n = self.n_modes
        if isinstance(n_modes, bool) or not isinstance(n_modes, int | np.integer):
            raise ValueError(
                f"n_modes must be an integer in [{n}, {MAX_MODES}] (at least the model's {n} "
                f"modes), got {n_modes!r}"
            )
        if not n <= int(n_modes) <= MAX_MODES:
            raise ValueError(
                f"n_modes must be an integer in [{n}, {MAX_MODES}] (at least the model's {n} "
                f"modes), got {n_modes!r}"
            )
        n_modes = int(n_modes)
        if n_modes == n:
            return self
        if self.beam is None:
            raise ValueError(
                f"n_modes={n_modes}: the model has no beam (beam=None) to take modes beyond its "
                f"{n} from; build it with FlexarmModel.from_beam"
            )
        b = self.beam
        beam = solve_beam_modes(
            rho=b.rho, EI=b.EI, length=b.length, hub_inertia=b.hub_inertia,
            payload_mass=b.payload_mass, payload_inertia=b.payload_inertia, n_modes=n_modes,
        )  # fmt: skip
        extra = slice(n, n_modes)
        try:
            return replace(
                self,
                h=self.h + tuple(float(x) for x in self.l1 * beam.mass_moments()[extra]),
                omega=self.omega + tuple(float(x) for x in beam.omega[extra]),
                zeta=self.zeta + (HIGHER_MODE_DAMPING,) * (n_modes - n),
                phi0p=self.phi0p + tuple(float(x) for x in beam.slope_at_hub[extra]),
                phil=self.phil + tuple(float(x) for x in beam.tip_shape[extra]),
                beam=beam,
            )
        except ValueError as err:
            raise ValueError(f"n_modes={n_modes}: {err}") from None

    # ------------------------------------------------------------------ serialization

    def to_dict(self) -> dict[str, Any]:
        """The model as JSON-compatible constructor arguments (what an env spec stores).

        Returns:
            The fields as floats and lists, and ``beam`` as the arguments of
            :func:`~flexarm_gym.dynamics.beam.solve_beam_modes` (or None): :meth:`from_dict`
            solves the same eigenproblem again, so the rebuilt model is equal, mode shapes
            included.
        """
        beam = self.beam
        return {
            "l1": self.l1, "l2": self.l2, "J1t": self.J1t, "J2t": self.J2t, "h3": self.h3,
            "h": list(self.h), "omega": list(self.omega), "zeta": list(self.zeta),
            "phi0p": list(self.phi0p), "phil": list(self.phil),
            "joint_damping": list(self.joint_damping),
            "exact_kinetic_energy": self.exact_kinetic_energy,
            "beam": None if beam is None else {
                "rho": float(beam.rho), "EI": float(beam.EI), "length": float(beam.length),
                "hub_inertia": float(beam.hub_inertia),
                "payload_mass": float(beam.payload_mass),
                "payload_inertia": float(beam.payload_inertia), "n_modes": beam.n_modes,
            },
        }  # fmt: skip

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> FlexarmModel:
        """The model :meth:`to_dict` wrote.

        Args:
            d: A dict of :meth:`to_dict`'s form.

        Returns:
            The model (validated as any FlexarmModel).

        Raises:
            ValueError: For unknown keys or a bad value.
        """
        if not isinstance(d, Mapping):
            raise ValueError(f"FlexarmModel.from_dict takes a dict, got {d!r}")
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown FlexarmModel keys {sorted(unknown)}; known: {sorted(known)}")
        args = dict(d)
        beam = args.pop("beam", None)
        if isinstance(beam, Mapping):
            beam = solve_beam_modes(**beam)
        elif beam is not None and not isinstance(beam, BeamModes):
            raise ValueError(f"FlexarmModel beam must be None or a dict, got {beam!r}")
        elif "beam" not in d:
            beam = _published_beam()
        return cls(**args, beam=beam)

    # ------------------------------------------------------------------ constants

    @property
    def n_modes(self) -> int:
        """Number of assumed modes n."""
        return len(self.omega)

    @property
    def nq(self) -> int:
        """Number of generalized coordinates, 2 + n."""
        return 2 + self.n_modes

    @property
    def K(self) -> np.ndarray:
        """Stiffness matrix diag(0, 0, omega_i^2), (2+n, 2+n)."""
        return self._K

    @property
    def D(self) -> np.ndarray:
        """Damping matrix diag(joint damping, 2 zeta_i omega_i), (2+n, 2+n)."""
        return self._D

    @property
    def G(self) -> np.ndarray:
        """Input matrix of the motor torques, eq. (4), (2+n, 2)."""
        return self._G

    @property
    def deflection_mass(self) -> np.ndarray:
        """N_ij of the exact-kinematics term (zeros unless ``exact_kinetic_energy``), (n, n)."""
        return self._N

    # ------------------------------------------------------------------ dynamics

    def _split(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        q = np.asarray(q, dtype=float)
        if q.shape[-1:] != (self.nq,):
            raise ValueError(f"q must have last dimension {self.nq}, got shape {q.shape}")
        return q, np.cos(q[..., 1]), np.sin(q[..., 1])

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """Inertia matrix M(q), eq. (11), shape (..., 2+n, 2+n)."""
        q, c2, s2 = self._split(q)
        delta = q[..., 2:]
        coupling = delta @ self._h  # H = sum h_i delta_i
        extra = np.einsum("...i,ij,...j->...", delta, self._N, delta)
        M = np.zeros(q.shape[:-1] + (self.nq, self.nq))
        M[..., 0, 0] = self.J1t + self.J2t + 2 * self.h3 * c2 - 2 * coupling * s2 + extra
        M[..., 0, 1] = M[..., 1, 0] = self.J2t + self.h3 * c2 - coupling * s2 + extra
        M[..., 1, 1] = self.J2t + extra
        M[..., 0, 2:] = M[..., 2:, 0] = self._h * c2[..., None]
        idx = np.arange(2, self.nq)
        M[..., idx, idx] = 1.0
        return M

    def mass_matrix_derivatives(self, q: np.ndarray) -> np.ndarray:
        """Partial derivatives dM/dq_k, shape (..., 2+n, 2+n, 2+n) indexed [..., k, i, j]."""
        q, c2, s2 = self._split(q)
        delta = q[..., 2:]
        coupling = delta @ self._h
        dM = np.zeros(q.shape[:-1] + (self.nq,) * 3)
        # theta2
        dM[..., 1, 0, 0] = -2 * self.h3 * s2 - 2 * coupling * c2
        dM[..., 1, 0, 1] = dM[..., 1, 1, 0] = -self.h3 * s2 - coupling * c2
        dM[..., 1, 0, 2:] = dM[..., 1, 2:, 0] = -self._h * s2[..., None]
        # delta_k
        n_delta = 2 * (delta @ self._N)  # d(delta^T N delta)/d delta_k
        k = np.arange(2, self.nq)
        dM[..., k, 0, 0] = -2 * self._h * s2[..., None] + n_delta
        dM[..., k, 0, 1] = dM[..., k, 1, 0] = -self._h * s2[..., None] + n_delta
        dM[..., k, 1, 1] = n_delta
        return dM

    def coriolis_matrix(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """Factorization S(q, qd) of eq. (12) from the Christoffel symbols; Mdot = S + S^T.

        ``S_ij = sum_k Gamma_ijk qd_k`` with ``Gamma_ijk = (dM_ij/dq_k + dM_ik/dq_j -
        dM_jk/dq_i) / 2``, which equals ``Mdot/2 + (B - B^T)/2`` with
        ``B_ij = sum_k dM_ik/dq_j qd_k``.
        """
        qd = np.asarray(qd, dtype=float)
        dM = self.mass_matrix_derivatives(q)
        Mdot = np.einsum("...kij,...k->...ij", dM, qd)
        B = np.einsum("...jik,...k->...ij", dM, qd)
        return 0.5 * Mdot + 0.5 * (B - np.swapaxes(B, -1, -2))

    def momentum_coriolis_term(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """S^T qd = dT/dq = (1/2) [qd^T dM/dq_k qd]_k, the beta of the residual (16)."""
        qd = np.asarray(qd, dtype=float)
        dM = self.mass_matrix_derivatives(q)
        return 0.5 * np.einsum("...kij,...i,...j->...k", dM, qd, qd)

    def coriolis(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """Coriolis and centrifugal vector c(q, qd) = S qd = Mdot qd - S^T qd, (..., 2+n)."""
        qd = np.asarray(qd, dtype=float)
        dM = self.mass_matrix_derivatives(q)
        Mdot_qd = np.einsum("...kij,...k,...j->...i", dM, qd, qd)
        return Mdot_qd - 0.5 * np.einsum("...kij,...i,...j->...k", dM, qd, qd)

    def generalized_momentum(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """P = M(q) qd, eq. (13), (..., 2+n)."""
        return np.einsum("...ij,...j->...i", self.mass_matrix(q), qd)

    def forward_dynamics(self, q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Accelerations qdd for a generalized force ``tau`` (..., 2+n) (e.g. G u + J^T F).

        Solves M qdd = tau - c - K q - D qd with the Schur complement of the identity block
        M_deltadelta = I: a 2x2 solve instead of a (2+n)x(2+n) one.
        """
        q = np.asarray(q, dtype=float)
        qd = np.asarray(qd, dtype=float)
        tau = np.asarray(tau, dtype=float)
        if tau.shape[-1:] != (self.nq,):
            raise ValueError(f"tau must have last dimension {self.nq}, got shape {tau.shape}")
        rhs = tau - self.coriolis(q, qd) - q @ self._K.T - qd @ self._D.T
        M = self.mass_matrix(q)
        A = M[..., :2, :2]
        B = M[..., :2, 2:]
        schur = A - B @ np.swapaxes(B, -1, -2)
        rhs_theta = rhs[..., :2] - np.einsum("...ij,...j->...i", B, rhs[..., 2:])
        qdd_theta = np.linalg.solve(schur, rhs_theta[..., None])[..., 0]
        qdd_delta = rhs[..., 2:] - np.einsum("...ji,...j->...i", B, qdd_theta)
        return np.concatenate([qdd_theta, qdd_delta], axis=-1)

    def kinetic_energy(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """T = qd^T M qd / 2 (J)."""
        return 0.5 * np.einsum("...i,...i->...", qd, self.generalized_momentum(q, qd))

    def potential_energy(self, q: np.ndarray) -> np.ndarray:
        """Elastic energy q^T K q / 2 (J); no gravity in the horizontal plane."""
        q = np.asarray(q, dtype=float)
        return 0.5 * np.einsum("...i,ij,...j->...", q, self._K, q)

    # ------------------------------------------------------------------ outputs

    def clamped_angles(self, q: np.ndarray) -> np.ndarray:
        """Motor (clamped) angles theta_c = (th1, th2 + sum phi_i'(0) delta_i), eq. (7)."""
        q = np.asarray(q, dtype=float)
        return np.stack([q[..., 0], q[..., 1] + q[..., 2:] @ np.array(self.phi0p)], axis=-1)

    def clamped_rates(self, qd: np.ndarray) -> np.ndarray:
        """Rates of the clamped angles (the output map (7) is linear)."""
        return self.clamped_angles(qd)

    def tip_deflection(self, q: np.ndarray) -> np.ndarray:
        """Tip deflection seen from the forearm root, y_tip, eq. (8) (rad)."""
        q = np.asarray(q, dtype=float)
        return q[..., 2:] @ self._tip_output

    # ------------------------------------------------------------------ kinematics

    def mode_shapes(self, s: np.ndarray | float) -> np.ndarray:
        """phi_i(s) along the forearm, shape s.shape + (n,).

        The preset has no mode shapes of its own: it uses the fitted beam's, scaled to the
        published tip values. A model without ``beam`` knows phi only at s = 0 and s = l2.
        """
        s = np.asarray(s, dtype=float)
        if np.any(~np.isfinite(s)) or np.any(s < 0) or np.any(s > self.l2 * (1 + 1e-12)):
            raise ValueError(f"forearm arc length must lie in [0, {self.l2}] m, got {s}")
        if self.beam is not None:
            return self.beam.shape(s)[..., : self.n_modes] * self._shape_scale
        at_tip = np.isclose(s, self.l2)
        if not np.all(at_tip | (s == 0)):
            raise ValueError(
                "this model has no mode shapes inside the forearm (beam=None); "
                f"only s = 0 or s = l2 = {self.l2} m, got {s}"
            )
        return at_tip[..., None] * np.array(self.phil)

    def _check_link(self, link: int, s: np.ndarray) -> np.ndarray:
        if link not in (1, 2) or isinstance(link, bool):
            raise ValueError(f"link must be 1 or 2, got {link!r}")
        s = np.asarray(s, dtype=float)
        length = self.l1 if link == 1 else self.l2
        if np.any(~np.isfinite(s)) or np.any(s < 0) or np.any(s > length * (1 + 1e-12)):
            raise ValueError(f"arc length on link {link} must lie in [0, {length}] m, got {s}")
        return s

    def point(self, q: np.ndarray, link: int, s: np.ndarray | float) -> np.ndarray:
        """World position (m) of arc length ``s`` on link 1 or 2, shape broadcast(q, s) + (2,).

        Link 1: ``s (cos th1, sin th1)``. Forearm: ``p1 + R(th1 + th2) (s, w(s))`` with
        ``w(s) = sum phi_i(s) delta_i``.
        """
        s = self._check_link(link, s)
        q = np.asarray(q, dtype=float)
        th1 = q[..., 0]
        if link == 1:
            return np.stack([s * np.cos(th1), s * np.sin(th1)], axis=-1)
        a = th1 + q[..., 1]
        w = self._deflection(q, s)
        ca, sa = np.cos(a), np.sin(a)
        if s.ndim:
            ca, sa, th1 = ca[..., None], sa[..., None], th1[..., None]
        return np.stack(
            [
                self.l1 * np.cos(th1) + s * ca - w * sa,
                self.l1 * np.sin(th1) + s * sa + w * ca,
            ],
            axis=-1,
        )

    def _deflection(self, q: np.ndarray, s: np.ndarray) -> np.ndarray:
        """w(s) for q (..., nq) and s (m,) or scalar: shape (..., m) or (...)."""
        phi = self.mode_shapes(s)
        if s.ndim:
            return np.einsum("mi,...i->...m", phi.reshape(-1, self.n_modes), q[..., 2:]).reshape(
                q.shape[:-1] + s.shape
            )
        return q[..., 2:] @ phi

    def jacobian(self, q: np.ndarray, link: int, s: float) -> np.ndarray:
        """Jacobian dp/dq of the point at arc length ``s`` on ``link``, shape (..., 2, 2+n).

        A force F (world frame) applied there does generalized force ``J^T F`` on all
        coordinates, the modes included.
        """
        s = self._check_link(link, s)
        if s.ndim:
            raise ValueError(f"jacobian takes a scalar arc length, got shape {s.shape}")
        q = np.asarray(q, dtype=float)
        th1 = q[..., 0]
        J = np.zeros(q.shape[:-1] + (2, self.nq))
        if link == 1:
            J[..., 0, 0] = -s * np.sin(th1)
            J[..., 1, 0] = s * np.cos(th1)
            return J
        a = th1 + q[..., 1]
        ca, sa = np.cos(a), np.sin(a)
        phi = self.mode_shapes(s)
        w = q[..., 2:] @ phi
        # d/d(th1 + th2) of R(a) (s, w) is R(a) (-w, s)
        J[..., 0, 1] = -s * sa - w * ca
        J[..., 1, 1] = s * ca - w * sa
        J[..., 0, 0] = J[..., 0, 1] - self.l1 * np.sin(th1)
        J[..., 1, 0] = J[..., 1, 1] + self.l1 * np.cos(th1)
        J[..., 0, 2:] = -sa[..., None] * phi
        J[..., 1, 2:] = ca[..., None] * phi
        return J

    def contact_generalized_force(
        self, q: np.ndarray, link: int, s: float, force: np.ndarray
    ) -> np.ndarray:
        """Generalized force J(q, link, s)^T F of a world-frame force F (N) on the robot."""
        return np.einsum("...ki,...k->...i", self.jacobian(q, link, s), np.asarray(force, float))
