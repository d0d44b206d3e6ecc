"""A pilot on the RC link, as a scheduled fault: mode switches (--pilot-mode-at) and a disarm
(--pilot-disarm-at), applied as the vehicle's own mode logic would apply an RC mode switch."""

import sys

from .consts import now


class Pilot:
    def pilot_update(self):
        el = now() - self.t0
        while self.pilot_next < len(self.a.pilot_modes) and el >= self.a.pilot_modes[self.pilot_next][0]:
            _, mode = self.a.pilot_modes[self.pilot_next]
            self.pilot_next += 1
            if self.ap:
                r = self.set_mode_ap(mode[0])
            else:
                r = self.set_mode_px4(mode[0], mode[1])
            sys.stderr.write(f"mock: pilot mode switch {mode} -> result {r}, custom_mode {self.mode}\n")
            self.pilot_events.append(dict(t=now(), event="mode", mode=list(mode), result=r,
                                          custom_mode=self.mode))
        t_disarm = self.a.pilot_disarm_at
        if t_disarm is not None and not self.pilot_disarmed and el >= t_disarm:
            self.pilot_disarmed = True
            was = self.armed
            self.disarm()  # the pilot's disarm switch: no landed check
            sys.stderr.write(f"mock: pilot disarm (was armed: {was})\n")
            self.pilot_events.append(dict(t=now(), event="disarm", was_armed=was))
