"""The 3-minute soak: the recording graph in real time, episode after episode (`vital bench soak`'s
code; the 30-minute figures go in docs/reliability.md). Rates and memory are printed, not asserted
(they are the machine's); what must hold on any machine is asserted."""

import json

from vital_nodes.bench_soak import bench_soak


def test_three_minutes_of_recording_lose_nothing_and_every_bag_reads_back(tmp_path):
    report = bench_soak(minutes=3.0, height=48, width=64, out=str(tmp_path))
    print("soak:", json.dumps(report))
    assert report["episodes"] >= 3 and report["unfinished"] == []
    assert report["damaged"] == {}  # every episode read back whole by rosbags and by mcap
    assert report["lost"] == 0 and report["overflowed"] == 0
    assert report["killed_at_stop"] == []  # every node exited within 5 s of SIGINT
    for name, fds in report["open_fds"].items():  # a descriptor kept per episode would show over the episodes
        assert fds["end"] <= fds["first_episode"] + 2, (name, fds)
    for name, rss in report["rss_mb_at_saves"].items():  # sampled as each episode was saved
        assert 2 <= rss["saves"] == len(rss["all"]) <= report["episodes"] and rss["first"] > 0, (name, rss)
