"""
What a driver says of its link (``driver/link``), taken by the tracker.

``LinkFollowing`` is the supervisor's part that takes the link's latency (the
feedforward leads by it, unless ``latency`` was set) and the commands the line carries
(``command_rate_limit``, else ``1 / command_time``; unless ``command_rate`` was set).
"""
from __future__ import annotations

import math

from pam_core.driver.codec import link_latency
from pam_core.settings import SettingError

from .design import commands_per_sample, feedforward_lead, line_command_rate


def _number(value) -> float | None:
    try:
        number = float(value)
    except (TypeError, ValueError):
        return None
    return number if math.isfinite(number) else None


class LinkFollowing:
    """
    The link's latency and command rate (a mixin of ``TrackerSupervisor``).

    Uses the coordinator's ``lock``, ``link``, ``settings``, ``latency``,
    ``latency_source``, ``command_rate_allowed``, ``command_rate_source``, ``rate``,
    ``commands``, ``command_rate``, ``tracker``, ``log`` and ``_redesign``.
    """

    def on_link(self, values: dict) -> None:
        """
        Take what a driver publishes of its link (``driver/link``: baud, link_latency, ...).

        The latency becomes the link's unless ``latency`` was set explicitly (a running
        tracker ramps its feedforward lead to it over ``blend_time``); the command rate
        the link's share (``design.line_command_rate``) unless ``command_rate`` was set.
        """
        with self.lock:
            self.link = dict(values)
            self._take_link_command_rate(values)
            latency = _number(values.get("link_latency"))
            if latency is None and _number(values.get("baud")) is not None:
                latency = link_latency(_number(values["baud"]))
            if latency is None or not (0.0 <= latency < 1.0):
                self.log("warning", f"driver/link without a usable latency: {values}")
                return
            if self.settings.explicit_latency is not None:
                self.log("info", f"link latency {latency * 1e3:.1f} ms (driver/link); keeping "
                         f"the latency parameter, {self.latency * 1e3:.1f} ms")
                return
            if self.latency_source == "driver/link" and math.isclose(latency, self.latency):
                return
            self.latency, self.latency_source = latency, "driver/link"
            self.tracker.install(feedforward_lead=feedforward_lead(latency, self.command_rate),
                                 input_delay=latency, fade=self.settings.blend_time)
            self.log("info", f"latency {latency * 1e3:.1f} ms from driver/link "
                     f"(baud {values.get('baud', '?')}): the feedforward leads by it")

    def _take_link_command_rate(self, values: dict) -> None:
        """Take the commands/s the link carries (``command_rate_limit`` or ``command_time``)."""
        if self.settings.explicit_command_rate is not None:
            return
        limit = _number(values.get("command_rate_limit"))
        command_time = 1.0 / limit if limit is not None and limit > 0.0 \
            else _number(values.get("command_time"))
        if command_time is None or not command_time > 0.0:
            return
        allowed = line_command_rate(command_time)
        if self.command_rate_allowed is not None and math.isclose(allowed,
                                                                  self.command_rate_allowed):
            return
        self.command_rate_allowed, self.command_rate_source = allowed, "driver/link"
        if commands_per_sample(allowed, self.rate) != self.commands:
            try:
                self._redesign(self.rate)
            except SettingError as exc:
                self.log("warning", f"commands between samples not designed ({exc}): one "
                         "command per sample")
                self.command_rate_allowed = None
                return
        self.log("info", f"commands: {allowed:.4g}/s allowed by driver/link, "
                 f"{self.commands} per sample at {self.rate:.4g} Hz")
