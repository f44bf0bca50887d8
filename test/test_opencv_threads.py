"""The node's OpenCV thread count per frame (ros/opencv_threads.py): at auto one thread on
every route, OpenCV's pool on the keypoint route once one thread falls behind the camera for
two windows running; a count set by hand holds everywhere."""

from __future__ import annotations

from sky_filter_ros.ros.opencv_threads import POOL, WINDOW, OpenCvThreads


class Camera:
    """The node's counters as its frames arrive: received, and dropped as backlog."""

    def __init__(self) -> None:
        self.received = self.backlog = 0

    def feed(self, policy: OpenCvThreads, windows: list[int],
             with_keypoints: bool = True) -> list[str]:
        """A frame done, then windows of ``WINDOW`` arrivals with the given backlog drops each
        (a frame done after each arrival); what the policy said."""
        said = [policy.frame_done(with_keypoints, self.received, self.backlog)]
        for drops in windows:
            for i in range(WINDOW):
                self.received += 1
                self.backlog += 1 if i < drops else 0
                said.append(policy.frame_done(with_keypoints, self.received, self.backlog))
        return [s for s in said if s]


def feed(policy: OpenCvThreads, windows: list[int]) -> list[str]:
    return Camera().feed(policy, windows)


def test_auto_runs_one_thread_on_every_route_while_it_keeps_up():
    policy = OpenCvThreads(0)
    assert policy.count(with_keypoints=False) == 1
    assert policy.count(with_keypoints=True) == 1
    assert feed(policy, [2, 0, 2, 0, 2]) == []  # a few drops, never two windows running
    assert policy.count(with_keypoints=True) == 1 and policy.pool_reason == ""


def test_auto_turns_to_the_pool_on_the_keypoint_route_after_two_windows_behind():
    policy = OpenCvThreads(0)
    said = feed(policy, [0, 3, 3, 3])
    assert len(said) == 1 and f"3 of the last {WINDOW} frames" in said[0]
    assert policy.count(with_keypoints=True) == POOL
    assert policy.count(with_keypoints=False) == 1  # the mask routes keep one thread


def test_one_window_behind_is_a_hiccup_and_another_route_starts_afresh():
    policy, camera = OpenCvThreads(0), Camera()
    assert camera.feed(policy, [30]) == []  # a start-up hiccup fills one window
    # the mask route runs in between: the keypoint route's windows start again
    assert camera.feed(policy, [30], with_keypoints=False) == []
    assert camera.feed(policy, [30]) == []
    assert policy.count(with_keypoints=True) == 1
    assert camera.feed(policy, [30]) != []  # the second window running


def test_a_count_set_by_hand_holds_on_every_route_whatever_is_dropped():
    policy = OpenCvThreads(3)
    assert feed(policy, [30, 30, 30]) == []
    assert policy.count(with_keypoints=True) == policy.count(with_keypoints=False) == 3
