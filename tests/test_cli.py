from __future__ import annotations

from conftest import run_cli


def test_help_lists_every_stage():
    res = run_cli("--help")
    assert res.returncode == 0
    for name in ("ingest", "fit", "envelope", "simulate", "report", "bench"):
        assert name in res.stdout


def test_usage_error_exits_2():
    res = run_cli("fit")
    assert res.returncode == 2
    assert "Traceback" not in res.stderr
    res = run_cli("no-such-command")
    assert res.returncode == 2


def test_bench_trials_is_a_campaign_option() -> None:
    from conftest import assert_clean_error, run_cli

    assert_clean_error(
        run_cli("bench", "lasa", "--trials", "5"), "--trials is an option of `pipeline bench campaign`"
    )


def test_scheduling_options_are_refused_where_they_mean_nothing(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from conftest import assert_clean_error, run_cli

    out = str(tmp_path / "run")

    assert_clean_error(
        run_cli("bench", "lasa", "--priority", "80"),
        "--seconds, --priority and --watch are options of `pipeline bench soak`",
    )
    assert_clean_error(
        run_cli("bench", "runtime", "--watch"),
        "--seconds, --priority and --watch are options of `pipeline bench soak`",
    )
    assert_clean_error(run_cli("simulate", "-o", out, "--priority", "80"), "--priority need --transport")
    assert_clean_error(
        run_cli("simulate", "-o", out, "--transport", "zenoh", "--priority", "80"),
        "--priority needs --realtime",
    )
