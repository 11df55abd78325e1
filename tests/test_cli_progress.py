"""Progress on long work (issue 16 item 4): tqdm bars with done/total, elapsed and ETA on a
terminal, nothing when not a terminal or with --quiet; the compare table's legend and
'not reached'."""

from __future__ import annotations

import io
import json

from offboard.cli import main
from offboard.cli.compare import LEGEND, NOT_REACHED, format_table
from offboard.cli.progress import ProgressBar


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_a_terminal_gets_done_total_elapsed_and_eta():
    term = Terminal()
    with ProgressBar("offboard compare", "flights", stream=term) as bar:
        for done in range(1, 6):
            bar(done, 5)
    text = term.getvalue()
    assert "offboard compare" in text and "5/5" in text and "flights" in text
    assert "00:00<00:00" in text  # elapsed < ETA, as tqdm writes them


def test_quiet_or_not_a_terminal_writes_nothing():
    term, pipe = Terminal(), io.StringIO()
    for bar in (ProgressBar("x", "samples", quiet=True, stream=term),
                ProgressBar("x", "samples", stream=pipe)):  # fmt: skip
        bar(1, 2)
        bar(2, 2)
        bar.close()
    assert term.getvalue() == "" and pipe.getvalue() == ""


def test_compare_through_a_pipe_has_no_progress_and_the_table_has_a_legend(capsys):
    code = main(["compare", "--seeds", "1", "--scenarios", "paper", "--controllers", "pid",
                 "--duration", "1", "--json", "-"])  # fmt: skip
    out, err = capsys.readouterr()
    assert code == 0
    data = json.loads(out)
    assert data["results"]["pid"]["paper"]["reached_fraction"] == 0.0
    assert "\r" not in err and "flights/s" not in err  # capsys is no terminal
    assert NOT_REACHED in err and "reached: seeds that came within 0.5 m" in err


def _figures(reached: bool, t: float) -> dict:
    return {"reached": reached, "time_to_target_s": t}


def test_table_shows_not_reached_instead_of_the_duration():
    agg = {
        "rms_path_error_m": {"mean": 1.0}, "final_distance_m": {"mean": 2.0},
        "max_thrust": {"worst": 0.9}, "saturated_fraction": {"mean": 0.1},
        "input_total_variation": {"mean": 3.0}, "controller_step_ms": {"mean": 0.5},
    }  # fmt: skip
    results = {"improved": {"paper": agg}, "pid": {"paper": agg}, "paper": {"paper": agg}}
    per_seed = {
        "improved": {"paper": [_figures(True, 9.0), _figures(True, 11.0)]},
        "pid": {"paper": [_figures(False, 20.0), _figures(False, 20.0)]},
        "paper": {"paper": [_figures(True, 8.0), _figures(False, 20.0)]},
    }
    lines = format_table(results, per_seed).splitlines()
    improved = next(x for x in lines if x.startswith("paper     improved"))
    pid = next(x for x in lines if x.startswith("paper     pid"))
    paper = next(x for x in lines if x.startswith("paper     paper"))
    assert "2/2" in improved and "10.00" in improved and "11.00" in improved
    assert pid.count(NOT_REACHED) == 2 and "20.00" not in pid
    # one seed reached at 8 s: its mean is 8, the worst is the seed that never reached
    assert "1/2" in paper and "8.00" in paper and paper.count(NOT_REACHED) == 1
    assert "\n".join(lines).replace("\n", " ").count("t_mean / t_worst") == 1
    assert LEGEND.split(";")[0] in " ".join(lines)
