"""Re-record the conformance kit's loaded stance ticks (package data ``loaded_stance.json``).

Run after a change of the shipped robot model or of the reference stack::

    python -m flatslip.core.conformance.record

The file is small (three ticks: the state the WBC saw and the command it got); see
:func:`flatslip.core.conformance.record_loaded_stance`.
"""

from __future__ import annotations

import json
import sys


def main() -> int:
    from flatslip.core.conformance import LOADED_STANCE_FILE, record_loaded_stance

    data = record_loaded_stance()
    LOADED_STANCE_FILE.write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
    ratios = ", ".join(f"{t['t']:.3f} s: {100 * t['max_torque_ratio']:.0f} %" for t in data["ticks"])
    print(f"wrote {LOADED_STANCE_FILE} ({len(data['ticks'])} ticks; largest |tau|/limit {ratios})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
