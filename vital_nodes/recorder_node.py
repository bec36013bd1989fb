"""recorder_node: one rosbag2 bag per episode under <out>/<task>/episode_NNNN, written by vital.io.bags.

Subscribes with raw=True and writes the CDR bytes it receives unchanged, stamped with the receive
time (the node clock: /clock under use_sim_time). Start, stop and discard come from std_srvs/Trigger
services (/recorder/start, /recorder/stop, /recorder/discard) or from the teleop buttons on
/teleop/episode_event ("start", "success" / "failure" stop with that label, "discard"). Episode facts
(task, seed, pad) come from the first ground truth of the sim received after the start (a start
pressed on a new episode's first state can reach the recorder before that state does; a different
task restarts the episode in that task's folder), else from the parameters; when the sim-only
/sim/object_poses is among the recorded topics, that ground truth also names the task's objects in
the order of their poses (``objects`` in custom_data, vital.io.topics.OBJECT_NAMES). A write error (a full
disk) ends the episode with an error; the finished episodes are separate files and stay intact.
Latched topics (/tf_static, /robot_description: sent once) are kept and written at the start of
every episode, so that each bag has them.

Writing happens off the executor, on vital.io.recording's writer thread (a queue of 5 s of every
stream), behind reliable subscriptions 100 deep; what was lost (publisher sequence gaps, a full
queue) and the gaps in each stream go into the bag's custom_data and /recorder/status. Chunks reach
the disk every second of wall time as well as on size, and the file is fsynced at the episode's end.
A stop returns at once; the bag is finished when its metadata.yaml appears.

Every status (latched) names this recorder (``node``) and, for each topic it subscribes to, the
publishers it has discovered (``sources``): what a node waiting for it (wait_for_nodes) needs to know
before sending what must not be lost, since its own view of the graph cannot tell.
"""

from __future__ import annotations

from pathlib import Path

from rclpy.clock import Clock, ClockType
from std_srvs.srv import Trigger

from vital.io import bags, recording
from vital.io import lab_messages as lm
from vital.io import messages as msg
from vital.io import topics as t

from .ros import LabNode, describe, now_ns, publisher_sources, raw_publisher, raw_subscription, relative, run

RECORDER_DEPTH = 100  # per recorded topic: 10 s at the sim's rate, however long the executor is busy
SOURCES_EVERY_S = 0.1  # how often the discovered publishers are looked at (a change is published)


class RecorderNode(LabNode):
    def __init__(self) -> None:
        super().__init__("recorder_node")
        self.declare_parameter("out", "bags", describe("bag root: episodes go to <out>/<task>/episode_NNNN"))
        self.declare_parameter("task", "usb_plug", describe(
            "task folder until the sim's ground truth names the episode's task"))
        self.declare_parameter("seed", 0, describe(
            "episode seed until the sim's ground truth names it", low=0, high=2**31 - 1))
        self.declare_parameter("pad", "train", describe("gel pad until the sim's ground truth names it"))
        self.declare_parameter("operator", "scripted", describe(
            "who demonstrated (custom_data): scripted, keyboard, vr, ..."))
        self.declare_parameter("topics", list(t.RECORDED_TOPICS), describe("topics to record"))
        self.declare_parameter("episodes", 0, describe(
            "record at most this many episodes (0: no limit)", low=0, high=1_000_000))
        p = lambda name: self.get_parameter(name).value  # noqa: E731
        self.root = Path(p("out"))
        self.facts = {"task": p("task"), "seed": p("seed"), "pad": p("pad"), "operator": p("operator")}
        self.episode: recording.Episode | None = None
        self.latched: dict[str, bytes] = {}  # the last message of each latched topic recorded
        self.facts_confirmed = False  # by a ground truth received since the start
        self.finished = 0
        self.max_episodes = p("episodes")
        self.topics = list(p("topics"))
        for topic in self.topics:
            t.topic_type(topic)  # ValueError naming an unknown topic
        self.status = raw_publisher(self, t.RECORDER_STATUS)
        self.queue = recording.EpisodeQueue(recording.EpisodeQueue.capacity_for(self.topics), self._on_done)
        # the executor serves ready subscriptions in creation order: the episode's facts (ground
        # truth) before the "start" they caused, and that before the first goal sent with it
        raw_subscription(self, t.GROUND_TRUTH, self._on_truth)
        raw_subscription(self, t.TELEOP_EVENTS, self._on_event)
        for topic in self.topics:  # deep reliable queues: nothing a publisher sent is overwritten unread
            raw_subscription(self, topic, lambda data, info, topic=topic: self._on_message(topic, data, info),
                             depth=RECORDER_DEPTH)
        for name, handler in ((t.RECORDER_START, self.start), (t.RECORDER_STOP, self.stop),
                              (t.RECORDER_DISCARD, self.discard)):
            self.create_service(Trigger, relative(name),
                                lambda request, response, handler=handler: self._serve(handler, response))
        self.sources: dict[str, list[str]] = {}
        self.last_status: dict = {}
        wall = Clock(clock_type=ClockType.STEADY_TIME)  # not /clock: use_sim_time's timers wait for the sim
        self.create_timer(1.0, self._every_second, clock=wall)
        self.create_timer(SOURCES_EVERY_S, self._look_at_sources, clock=wall)
        self._publish_status("idle")

    def _serve(self, handler, response):
        response.success, response.message = handler()
        return response

    def start(self) -> tuple[bool, str]:
        if self.episode is not None:
            return False, f"already recording {self.episode.path}"
        if self.max_episodes and self.finished >= self.max_episodes:
            return False, f"{self.finished} episodes recorded, the most asked for"
        path = bags.episode_dir(self.root, self.facts["task"])
        try:
            self.episode = recording.Episode(bags.EpisodeWriter(path, self.facts))
        except OSError as error:  # a read-only or full disk, a path that is a file: say so and stay up
            message = f"cannot create episode {path}: {error}"
            self.get_logger().error(message)
            self._publish_status("error", last=str(path), error=str(error))
            return False, message
        for topic, data in self.latched.items():
            self.queue.put(self.episode, topic, now_ns(self), data)
        self.facts_confirmed = False
        self.get_logger().info(f"recording {path}")
        self._publish_status("recording")
        return True, str(path)

    def stop(self, success: str = "unknown") -> tuple[bool, str]:
        """Close the episode: its bag is finished once the writer thread has written what is queued."""
        if self.episode is None:
            return False, "not recording"
        episode, self.episode = self.episode, None
        self.queue.close(episode, success=success)
        self.finished += 1
        return True, str(episode.path)

    def discard(self) -> tuple[bool, str]:
        if self.episode is None:
            return False, "not recording"
        episode, self.episode = self.episode, None
        self.queue.discard(episode)
        return True, f"discarded {episode.path}"

    def _on_done(self, kind: str, episode: recording.Episode, error: BaseException | None) -> None:
        """The writer thread's report on an episode it saved, discarded or lost to a write error."""
        if kind == "saved":
            report = episode.report()
            self.get_logger().info(f"saved {episode.path}: {episode.writer.message_count} messages, success "
                                   f"{episode.writer.facts.get('success')}, lost {report['lost_total']}, "
                                   f"gaps {report['gaps_total']}")
            self._publish_status("idle", last=str(episode.path), lost=report["lost_total"], gaps=report["gaps_total"])
        elif kind == "discarded":
            self.get_logger().info(f"discarded {episode.path}")
            self._publish_status("idle")
        else:
            self.get_logger().error(f"episode {episode.path} ended by a write error ({error}); it stays unfinished")
            self._publish_status("error", last=str(episode.path), error=str(error))

    def _on_message(self, topic: str, data: bytes, info: dict) -> None:
        if topic in t.LATCHED_TOPICS:  # sent once (tf_static, robot_description): every episode gets it
            self.latched[topic] = data
        if self.episode is not None and self.episode.failed.is_set():
            self.episode = None  # a write error ended it (the writer thread said so)
        if self.episode is not None:
            self.queue.put(self.episode, topic, now_ns(self), data, info.get("publication_sequence_number"))

    def _every_second(self) -> None:
        """Chunks reach the disk every second of wall time too, and the status shows the account."""
        if self.episode is not None and not self.episode.failed.is_set():
            self.queue.flush(self.episode)
            report = self.episode.report()
            self._publish_status("recording", current=str(self.episode.path), lost=report["lost_total"],
                                 gaps=report["gaps_total"], backlog=self.queue.backlog())

    def _on_truth(self, data: bytes) -> None:
        truth = lm.ground_truth_from_message(data)  # a bad one loses nothing: counted (BadInput), the episode goes on
        episode = {"task": truth["task"], "seed": truth["seed"], "pad": truth["pad"]}
        if t.OBJECT_POSES in self.topics and truth["task"] in t.OBJECT_NAMES:  # a sim bag: name its object poses
            episode.update(lm.object_facts(truth["task"]))
        if self.episode is None:  # facts of the episode about to be recorded
            self.facts.update(episode)
        elif not self.facts_confirmed:
            self.facts_confirmed = True
            if episode["task"] != self.episode.writer.facts["task"]:  # opened under the wrong task's folder
                self.get_logger().warning(f"the sim runs {episode['task']}, not {self.episode.writer.facts['task']}: "
                                          f"restarting the episode under {episode['task']}/")
                self.queue.discard(self.episode)
                self.episode = None
                self.facts.update(episode)
                self.start()
                self.facts_confirmed = True
            else:
                self.queue.update_facts(self.episode, **episode)

    def _on_event(self, data: bytes) -> None:
        event = msg.deserialize(data, t.TYPES[t.TELEOP_EVENTS]).data
        if event == "start":
            ok, text = self.start()
        elif event in ("success", "failure"):
            ok, text = self.stop(success=str(event == "success"))
        elif event == "discard":
            ok, text = self.discard()
        else:
            raise msg.BadMessage("unknown episode event", f"{event[:40]!r}; valid: start, success, failure, discard")
        if not ok:
            self.get_logger().warning(f"{event}: {text}")

    def _look_at_sources(self) -> None:
        sources = publisher_sources(self, self.subscriptions)
        if sources != self.sources:
            self.sources = sources
            self.status.publish(msg.json_string({**self.last_status, "sources": sources}))

    def _publish_status(self, state: str, **extra) -> None:
        self.last_status = {"state": state, "finished": self.finished, **extra,
                            "node": self.get_fully_qualified_name()}
        self.status.publish(msg.json_string({**self.last_status, "sources": self.sources}))

    def destroy_node(self) -> None:
        if self.episode is not None:  # shut down mid-episode: keep what was recorded
            self.stop(success="unknown")
        self.queue.stop()  # writes everything queued before the node goes
        super().destroy_node()


def main(args=None) -> int:
    return run(RecorderNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
