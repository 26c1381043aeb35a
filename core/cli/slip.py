"""``flatslip slip``: the passive SLIP gait and one planned stance, from the command line.

* ``flatslip slip fixed-point --speed V --apex H [--k K --l0 L] [--json]``: the passive
  periodic gait (touchdown angle from the vertical in degrees, stance and flight times,
  step length). ``--speed`` is a signed forward speed with |V| ≤ 1.7 m/s (the planners' limit,
  :data:`flatslip.core.types.PLANNER_SPEED_LIMIT`): 0 gives vertical
  bouncing (hopping in place, touchdown angle 0), a negative speed the mirrored gait.
* ``flatslip slip plan --speed V --apex H --td-vx VX --td-angle DEG [--json]``: one stance
  planned by ``flat_slip`` from the touchdown reached at angle DEG by the ballistic flight
  from an apex at height H with horizontal speed VX, toward the command (V, H).
"""

from __future__ import annotations

import argparse
import json
import math


def _params(args):
    from flatslip.core.numerics.slip import SlipParams

    return SlipParams.from_robot(None, stiffness=args.k, rest_length=args.l0)


def _positive(name):
    def conv(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if not (math.isfinite(value) and value > 0):
            raise argparse.ArgumentTypeError(f"{name} must be a positive number, got {text!r}")
        return value
    return conv


def _signed_speed(name):
    def conv(text: str) -> float:
        from flatslip.core.errors import InvalidInputError
        from flatslip.core.numerics.slip import check_speed

        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        try:
            return check_speed(value, "flatslip slip", name)
        except InvalidInputError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    return conv


def _cmd_fixed_point(args: argparse.Namespace) -> int:
    from flatslip.core.numerics.slip import passive_fixed_point

    fp = passive_fixed_point(args.speed, args.apex, _params(args))
    d = fp.as_dict()
    if args.json:
        print(json.dumps({k: d[k] for k in ("touchdown_angle_deg", "stance_time_s", "flight_time_s",
                                             "step_length_m", "k", "l0")}, indent=2))
        return 0
    print(f"passive SLIP gait at {args.speed:g} m/s, apex {args.apex:g} m (k = {d['k']:g} N/m, l0 = {d['l0']:g} m)")
    print(f"  touchdown angle  {d['touchdown_angle_deg']:8.3f} deg from vertical (foot ahead)")
    print(f"  stance time      {d['stance_time_s']:8.4f} s")
    print(f"  flight time      {d['flight_time_s']:8.4f} s")
    print(f"  step length      {d['step_length_m']:8.4f} m")
    print(f"  peak leg force   {d['peak_leg_force_n']:8.1f} N")
    return 0


def _cmd_plan(args: argparse.Namespace) -> int:
    from flatslip.core.api import build_stack
    from flatslip.core.numerics.slip import touchdown_state
    from flatslip.core.types import GaitCommand

    params = _params(args)
    # flat_slip from the registry, by the stack builder of flatslip run (no robot: the SLIP of
    # --k and --l0).
    options = {"params": params, "n_samples": args.samples}
    planner = build_stack({"stance_planner": "flat_slip"}, None, options={"stance_planner": options},
                          kinds=("stance_planner",))["stance_planner"]
    td = touchdown_state(args.td_vx, args.apex, math.radians(args.td_angle), params)
    command = GaitCommand(speed=args.speed, apex_height=args.apex)
    plan = planner.plan(td, command)
    lo = plan.liftoff
    if args.json:
        out = {
            "touchdown": {"x": td.x, "z": td.z, "xd": td.xd, "zd": td.zd},
            "duration_s": plan.duration,
            "samples": {
                "t": plan.t.tolist(), "x": plan.x.tolist(), "z": plan.z.tolist(),
                "xd": plan.xd.tolist(), "zd": plan.zd.tolist(),
                "u1": plan.u1.tolist(), "u2": plan.u2.tolist(),
                "fx": plan.force[:, 0].tolist(), "fz": plan.force[:, 1].tolist(),
            },
            "liftoff": {"x": lo.x, "z": lo.z, "xd": lo.xd, "zd": lo.zd},
            "target": {"x": plan.target.x, "z": plan.target.z, "xd": plan.target.xd, "zd": plan.target.zd},
            "value": plan.value,
            "k": params.stiffness,
            "l0": params.rest_length,
        }
        print(json.dumps(out, indent=2))
        return 0
    print(f"stance plan from touchdown x={td.x:.4f} z={td.z:.4f} xd={td.xd:.4f} zd={td.zd:.4f} "
          f"toward {args.speed:g} m/s, apex {args.apex:g} m; T = {plan.duration:.4f} s, V_S = {plan.value:.6g}")
    print(f"{'t':>7} {'x':>8} {'z':>8} {'xd':>8} {'zd':>8} {'u1':>9} {'u2':>8} {'fx':>8} {'fz':>8}")
    for i in range(len(plan.t)):
        print(f"{plan.t[i]:7.4f} {plan.x[i]:8.4f} {plan.z[i]:8.4f} {plan.xd[i]:8.4f} {plan.zd[i]:8.4f} "
              f"{plan.u1[i]:9.5f} {plan.u2[i]:8.4f} {plan.force[i, 0]:8.2f} {plan.force[i, 1]:8.2f}")
    print(f"lift-off x={lo.x:.4f} z={lo.z:.4f} xd={lo.xd:.4f} zd={lo.zd:.4f}  "
          f"(target z={plan.target.z:.4f} xd={plan.target.xd:.4f} zd={plan.target.zd:.4f}; x free)")
    return 0


def add_parser(subparsers) -> None:
    """Add ``slip`` with its ``fixed-point`` and ``plan`` subcommands."""
    p = subparsers.add_parser("slip", help="passive SLIP gait and flat-SLIP stance plans")
    sub = p.add_subparsers(dest="slip_command", metavar="SLIP_COMMAND")

    def common(q):
        q.add_argument("--speed", type=_signed_speed("--speed"), required=True,
                       help="commanded flight speed, m/s, signed (0 hops in place, |V| <= 1.5)")
        q.add_argument("--apex", type=_positive("--apex"), required=True, help="commanded apex CoM height, m")
        q.add_argument("--k", type=_positive("--k"), default=None, help="leg stiffness, N/m (default 4000)")
        q.add_argument("--l0", type=_positive("--l0"), default=None, help="leg rest length, m (default 0.40)")
        q.add_argument("--json", action="store_true", help="print JSON")

    fp = sub.add_parser("fixed-point", help="the passive periodic gait at a speed and apex height")
    common(fp)
    fp.set_defaults(func=_cmd_fixed_point)

    pl = sub.add_parser("plan", help="plan one stance from a touchdown state")
    common(pl)
    pl.add_argument("--td-vx", type=float, required=True, help="horizontal CoM speed at touchdown, m/s")
    pl.add_argument("--td-angle", type=float, required=True, help="touchdown leg angle from vertical, deg (foot ahead > 0)")
    pl.add_argument("--samples", type=int, default=21, help="number of printed samples (default 21)")
    pl.set_defaults(func=_cmd_plan)

    def _help(args, parser=p):
        parser.print_help()
        return 2

    p.set_defaults(func=_help)
