"""Prints the metrics of a reproduction run (scripts/reproduce.sh) as Markdown tables."""

import json
import pathlib
import sys


def fmt(value, scale=1.0, digits=1):
    if value is None:
        return "never" if digits >= 0 else "n/a"
    return f"{value * scale:.{digits}f}"


def main(root: str) -> None:
    runs = {}
    for path in sorted(pathlib.Path(root).glob("*/metrics.json")):
        runs[path.parent.name] = json.loads(path.read_text())
    print("| run | plant | v (m/s) | xtrack max (mm) | xtrack final (mm) | settle (s) | settle (m) "
          "| joint max (deg) | joint err final (mrad) | joint err p2p (mrad) | front R err (mm) | rear slip rms (mm/s) | energy (J) | RTF |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name, m in runs.items():
        s = m["scenario"]
        energy = m.get("battery_energy_j")
        print(
            f"| {name} | {s['plant']} | {s['speed_m_s']:.2f} | {fmt(m['rear_xtrack_max_m'], 1e3)} "
            f"| {fmt(m['rear_xtrack_final_m'], 1e3, 2)} | {fmt(m['settle_time_s'])} "
            f"| {fmt(m.get('settle_distance_m'), 1, 2)} | {fmt(m['joint_max_rad'], 57.29578)} "
            f"| {fmt(m['joint_error_final_rad'], 1e3, 1)} | {fmt(m['joint_error_p2p_final_rad'], 1e3, 1)} | {fmt(m['front_radius_error_m'], 1e3, 1)} "
            f"| {fmt(m['rear_lateral_slip_rms_m_s'], 1e3, 2)} | {'n/a' if energy is None else f'{energy:.1f}'} "
            f"| {m['sim_seconds'] / max(m['wall_seconds'], 1e-9):.0f} |"
        )


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "out/reproduction")
