"""``pytest -m bench -s tests/bench/test_bench_process.py``: see bench_process.py."""

import pytest

pytestmark = pytest.mark.bench


def test_process_speed_and_memory():
    from bench_process import main

    main()


def test_rerun_recording_cost_and_size():
    from bench_rerun import main

    main()


def test_batch_throughput():
    from bench_batch import main

    main()


def test_offline_selector_cost_and_memory():
    from bench_offline import main

    main()


def test_analysis_beside_a_reading_thread():
    from bench_gil import main

    main()


def test_realsense_compressed_log_throughput():
    from bench_realsense import main

    main([])


def test_video_log_throughput():
    from bench_video import main

    main([])
