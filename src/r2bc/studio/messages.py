"""What the studio's page is sent: its hello, the card before each episode, the episode's start and every
tick's state, and the session's progress beside them (a mixin of r2bc.studio.studio.Studio, whose attributes
these read)."""

from __future__ import annotations

from dataclasses import asdict

from r2bc.session import Plan, demonstrations
from r2bc.storage.episodes import episode_record
from r2bc.studio.live import LiveEpisode
from r2bc.web.pages import SLOW_LINK_MS, action_layout, agents_on_page
from r2bc.web.world import VIEW, agent_colour, geometry, lidar_rays, poses


class StudioMessages:
    def hello(self) -> dict:
        s = self.session
        return {"type": "hello", "task": self.task.name, "mode": s.config.mode, "n_agents": self.task.n_agents,
                "turns": s.config.turns, "teachers": s.config.teachers,
                **action_layout(self.task), "dt": self.task.dt, "horizon": self.task.horizon, "speed": self.options.speed,
                "agents": agents_on_page(self.task.n_agents), "controls": self.controls.mapping,
                "interventions": s.config.interventions, "intervention_seconds": s.config.intervention_seconds,
                "deadman": self.options.deadman, "slow_link_ms": SLOW_LINK_MS, "session": str(s.folder),
                "joint_gamepads": self.options.joint_gamepads,
                "views": list(self.options.views),
                **self._progress()}

    def _progress(self) -> dict:
        s = self.session
        demonstrations = [{"kind": "demonstration", "index": ep.record["index"], "agents": ep.record["agents"],
                           "return": ep.record["return"]} for ep in s.episodes]
        deployments = []
        for i, path in enumerate(s.deployments()):
            meta = episode_record(path)
            deployments.append({"kind": "deployment", "index": i, "return": meta.get("returns") or 0.0,
                                "agents": sorted({it["robot"] for it in meta.get("interventions", [])})})
        return {"demos": s.demos, "demos_per_agent": s.demos_per_agent(), "policy_version": s.version,
                "refit": self.jobs.state(), "watched": s.watched,
                "scores": [{"version": v, "demos": r["demos"], "normalized_score": r["normalized_score"]}
                           for v, r in sorted(s.scores.items())],
                "episodes": demonstrations[-200:] + deployments}

    def card(self) -> dict:
        plan = self.plan
        if self.phase == "done":
            title = f"Done: {demonstrations(self.session.demos)} in {self.session.folder}"
        elif plan.kind == "watch":
            title = "Watch the team; hold RB (or Shift) to take over the selected robot"
        elif not plan.drives:
            title = "Choosing the next robot: the team is being refit"
        elif len(plan.drives) == 1:
            i = plan.drives[0]
            title = f"You control robot {i + 1} ({agent_colour(i)[0]})" + (
                ": the one the team is least sure of" if plan.need else "")
        else:
            title = "You control every robot: " + ", ".join(
                f"robot {i + 1} ({agent_colour(i)[0]})" for i in plan.drives)
        card = {"type": "card", "phase": self.phase, "title": title, "plan": asdict(plan), "view": self.view,
                "pause_reason": self.pause_reason, "attempt": self.attempt, "seats": self.seats_status(),
                **self._progress()}
        if self.episode is None and self.view != "replay" and self.phase != "done":
            card["preview"] = self.preview(plan.seed)  # the next episode's start: your robot and its goal
        return card

    def personal(self, msg: dict, client: int) -> dict:
        """With several teachers each page is told its own seat's robot: ``plan.drives`` is what it drives (none:
        it sits this episode out), the card's title says so, and ``seats`` (the card's seat line) names every seat's
        robot."""
        seats = (msg.get("plan") or {}).get("seats")
        if not seats:
            return msg
        seat = self.seat_of(client)
        mine = [seats[seat]] if seat is not None and seats[seat] >= 0 else []
        out = {**msg, "plan": {**msg["plan"], "drives": mine}, "seat": seat}
        if msg["type"] == "card" and self.phase != "done" and msg["plan"]["kind"] == "demonstration":
            # short, so the card leaves the arena in view; the card's seat line names every seat's robot
            out["title"] = (f"You (seat {seat + 1}) control robot {mine[0] + 1} ({agent_colour(mine[0])[0]})" if mine
                            else f"Seat {seat + 1}: you sit this episode out" if seat is not None
                            else "This page watches")
        return out

    def _active_seats(self) -> list[int]:
        """The seats whose robots the demonstrator drives in the planned episode (seat 0 alone but with seats)."""
        seats = self.plan.seats if self.plan.kind == "demonstration" else ()
        return [j for j, a in enumerate(seats) if a >= 0] if seats else [0]

    def seats_status(self) -> list[dict]:
        """Every seat: the robot it drives this episode (-1: none), whether a page holds it, whether it is ready."""
        seats = self.plan.seats if self.plan.kind == "demonstration" else ()
        return [{"seat": j, "agent": a, "page": self.drivers[j] is not None, "ready": j in self.ready}
                for j, a in enumerate(seats)]

    def _episode_start_message(self) -> dict:
        ep = self.episode
        return {"type": "episode_start", "attempt": self.attempt, "plan": asdict(self.plan),
                "geometry": geometry(ep.env, self.task), "poses": poses(ep.env), "obs": ep.obs.tolist(),
                "tick": ep.t, "view": VIEW}

    def _state_message(self, ep: LiveEpisode, plan: Plan) -> dict:
        msg = {"type": "state", "attempt": self.attempt, "tick": ep.t,
               "time_left": round((self.task.horizon - ep.t) * self.task.dt, 2), "poses": poses(ep.env),
               "obs": ep.obs.tolist(), "applied_seq": self.applied_seq, "applied_sent": self.last_sent,
               "finished": ep.finished}
        if plan.drives and len(plan.drives) == 1:
            msg["lidar"] = lidar_rays(self.task, ep.obs, plan.drives[0])
        if plan.kind == "watch":
            msg["intervention"] = self.watch.status(ep.t)
        return msg
