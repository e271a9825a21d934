import multiprocessing as mp

import pytest

from cfswarm.mocap.frame import BodyPose
from cfswarm.mocap.truth import TruthBoard


def _read_in_child(block_name, queue):
    board = TruthBoard.attach(block_name)
    queue.put({name: (pose.position, pose.quaternion, pose.tracked) for name, pose in board.read().items()})
    board.close()


def test_truth_board_crosses_processes_and_survives_a_reader_exit():
    board = TruthBoard.create(["cf1", "cf2"])
    try:
        board.write({"cf1": BodyPose((1.0, 2.0, 3.0), (0.0, 0.0, 0.6, 0.8), True)})
        queue = mp.get_context("spawn").Queue()
        child = mp.get_context("spawn").Process(target=_read_in_child, args=(board.block_name, queue))
        child.start()
        seen = queue.get(timeout=30)
        child.join(timeout=30)
        assert seen["cf1"] == ((1.0, 2.0, 3.0), (0.0, 0.0, 0.6, 0.8), True)
        assert seen["cf2"] == ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), False)
        # The reader's exit must not have unlinked the owner's block.
        assert TruthBoard.attach(board.block_name).names == ("cf1", "cf2")
    finally:
        board.close()


def test_truth_board_refuses_names_that_do_not_fit():
    with pytest.raises(ValueError, match="longer than 32 bytes"):
        TruthBoard.create(["x" * 33])


def test_frame_json_round_trip_is_bit_exact():
    import json

    from cfswarm.mocap.frame import MocapFrame, frame_from_dict, frame_to_dict

    frame = MocapFrame(123, {"cf1": BodyPose((0.1 + 0.2, 1 / 3, -2.5e-17), (0.0, 0.0, 0.0, 1.0), False)}, 7)
    assert frame_from_dict(json.loads(json.dumps(frame_to_dict(frame)))) == frame


def test_reader_never_sees_a_half_written_pose_under_a_busy_writer():
    import threading

    board = TruthBoard.create(["a", "b"])
    reader = TruthBoard.attach(board.block_name)
    stop = threading.Event()

    def write_forever():
        k = 0.0
        while not stop.is_set():
            k += 1.0
            board.write({"a": BodyPose((k, k, k)), "b": BodyPose((k, k, k))})

    writer = threading.Thread(target=write_forever)
    writer.start()
    try:
        for _ in range(2000):
            poses = reader.read()
            values = {*poses["a"].position, *poses["b"].position}
            assert len(values) == 1, f"torn snapshot {poses}"
    finally:
        stop.set()
        writer.join()
        reader.close()
        board.close()
