"""Connection panel: MAVLink link state; mocap source, rate and body ids; which body is the vehicle; reconnect.

The link (re)connects by itself (``settings.link.url``: a UDP link hears the vehicle again as soon as it
sends, TCP reconnects every second); the panel says so while the heartbeat is missing. "Reconnect link"
sends ``ReconnectLink``: the loop closes and reopens the connection (refused while armed, 409). It also
lets the operator choose the vehicle's rigid body (``SetMocapBody``, refused while armed), and switch the mocap
source (``SetMocapSource``: kind and address, validated by the loop, 422-style refusal for a bad one, refused while
armed; the old source keeps running when the new one cannot start).
"""

from __future__ import annotations

import viser

from groundstation import commands_api as ca
from groundstation.commands_api import CommandOutcome
from groundstation.mocap.config import MocapKind
from groundstation.snapshot import Snapshot
from web.panels import PanelContext, client_of, fmt, set_text


class ConnectionPanel:
    def __init__(self, ctx: PanelContext) -> None:
        self.ctx = ctx
        gui = ctx.server.gui
        s = ctx.settings
        self.link = gui.add_markdown("link: —")
        self.mocap = gui.add_markdown("mocap: —")
        bodies = "  \n".join(f"- {b.id}: {b.name} ({b.role.value})" for b in s.mocap.bodies)
        gui.add_markdown(f"MAVLink `{s.link.url}`  \nmocap {s.mocap.kind.value} `{s.mocap.address}`  \n"
                         f"bodies:  \n{bodies}")
        ids = tuple(str(b.id) for b in s.mocap.bodies)
        vb = s.mocap.vehicle_body()
        self.body = gui.add_dropdown("vehicle body id", ids, initial_value=str(vb.id) if vb is not None else ids[0])
        self.body_button = gui.add_button("Use as vehicle", hint="not while armed")
        self.body_button.on_click(lambda e: self.use_body(client_of(e)))
        self.mocap_kind = gui.add_dropdown("mocap source", tuple(k.value for k in MocapKind),
                                           initial_value=s.mocap.kind.value)
        self.mocap_address = gui.add_text("mocap address", initial_value=s.mocap.address)
        self.mocap_button = gui.add_button("Switch mocap source", hint="not while armed")
        self.mocap_button.on_click(lambda e: self.switch_mocap(client_of(e)))
        self.reconnect_button = gui.add_button("Reconnect link", hint="close and reopen MAVLink (not while armed)")
        self.reconnect_button.on_click(lambda e: self.reconnect(client_of(e)))

    def reconnect(self, client: viser.ClientHandle | None = None) -> CommandOutcome:
        return self.ctx.send("reconnect link", ca.ReconnectLink(), client)

    def use_body(self, client: viser.ClientHandle | None = None) -> CommandOutcome:
        body_id = int(self.body.value)
        return self.ctx.send(f"vehicle body {body_id}", ca.SetMocapBody(body_id), client)

    def switch_mocap(self, client: viser.ClientHandle | None = None) -> CommandOutcome:
        kind, address = self.mocap_kind.value, self.mocap_address.value.strip()
        return self.ctx.send(f"mocap source {kind} {address}", ca.SetMocapSource(kind, address), client)

    def refresh(self, snap: Snapshot) -> None:
        ln, m = snap.link, snap.mocap
        state = "connected" if ln.connected else (
            "DISCONNECTED: no heartbeat yet, listening" if ln.heartbeat_age_s == float("inf")
            else "DISCONNECTED: heartbeat lost, reconnecting by itself (or press Reconnect link)")
        set_text(self.link, (f"link **{state}** · sysid {ln.system_id} · "
                             f"heartbeat {fmt(ln.heartbeat_age_s, 1, 's')} ago · bad packets {ln.packets_bad}"
                             f"{f' · from other senders {ln.packets_foreign}' if ln.packets_foreign else ''}"))
        set_text(self.mocap, (f"mocap **{snap.mocap_source or '—'}** · {fmt(m.rate_hz, 0, 'Hz')} · latency "
                              f"{fmt(m.latency_ms, 1, 'ms')} · frames {m.frames} · "
                              f"vehicle body {snap.vehicle_body_id}"))
