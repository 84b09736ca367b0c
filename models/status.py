"""Outcome codes of a simulation: a result carries its status instead of raising in `jit`."""

from __future__ import annotations

from enum import IntEnum


class Status(IntEnum):
    """Why a curve ends where it ends; `OK` means every output point is valid."""

    OK = 0
    MAX_STEPS = 1  # the adaptive solver ran out of steps
    YIELD = 2  # the state left the convex region of w1 (no stable elastic solution)
    NONFINITE = 3  # a NaN or Inf appeared in the state or outputs
    CONTROL = 4  # the unknown rates could not be found (Newton did not converge)
    LOST_CONTACT = 5  # Delta <= 0 or density outside (rho*_lp, rho_cp): grains out of contact
    SOLVER = 6  # any other solver failure
    CLOSE_PACKING = 7  # density at rho_cp to 1e-10: the seed energy diverges there (den4)
    DENSEST = 8  # hypoplasticity: void ratio at the densest e_d(p), f_d undefined below
    LOOSE = 9  # density between rho*_lp and rho_lp: w1 not jointly convex in (rho, Delta)
    STIFF = 10  # a fixed step too long for the state's fastest relaxation: RK4 unstable
    EXPONENT = 11  # n_D != 1/2 in a scene compiled without the energy's exponent
    LIMIT = 12  # no rates satisfy the control: Newton straddles a fold of the control

    @property
    def message(self) -> str:
        return {
            Status.OK: "ok",
            Status.MAX_STEPS: "maximum number of solver steps reached",
            Status.YIELD: "left the convex region of the elastic energy (yield)",
            Status.NONFINITE: "non-finite value in the solution",
            Status.CONTROL: "control equations did not converge",
            Status.LOST_CONTACT: "grains lost contact (Delta <= 0 or density out of range)",
            Status.SOLVER: "solver failure",
            Status.CLOSE_PACKING: "density reached random close packing rho_cp, where the "
                                  "elastic energy diverges",
            Status.DENSEST: "void ratio reached the densest e_d(p) of Bauer's law "
                            "(hypoplasticity's density factor is undefined below it)",
            Status.LOOSE: "density fell below random loose packing rho_lp, where the elastic "
                          "energy is no longer convex in density and compression (den4)",
            Status.STIFF: "the state relaxes too fast for the fixed step (explicit RK4 would "
                          "be unstable: more substeps or an adaptive solver)",
            Status.EXPONENT: "the parameters set n_D other than 1/2, but the scene was built "
                             "for the seed's sqrt(Delta) energy (terms.exponent = true)",
            Status.LIMIT: "no rates satisfy the control: the controlled tangent stiffness "
                          "changes sign between the rates tried (a limit point of the "
                          "response under this control, e.g. relaxation outweighing "
                          "elasticity), not a slow iteration",
        }[self]
