"""A pilot on the RC link, as a scheduled fault: mode switches (--pilot-mode-at) and a disarm
(--pilot-disarm-at), applied as the vehicle's own mode logic would apply an RC mode switch;
and a ground station's joystick (MANUAL_CONTROL) as PX4 1.14 takes it: sticks moved beyond
COM_RC_STICK_OV hand an auto mode (COM_RC_OVERRIDE bit 0) or OFFBOARD (bit 1) to the pilot in
POSCTL, and a joystick gone for COM_RC_LOSS_T fails safe (Hold for 5 s, then RTL), as measured
on PX4 1.14 SIH (2026-12-25). ArduPilot's personality takes no mode from it (ArduCopter's
pilot takes over with the mode switch); it takes the mode switch from RC_CHANNELS_OVERRIDE as
ArduCopter 4.5.7 SITL does: channel FLTMODE_CH from system SYSID_MYGCS, its position
(FLTMODE1-6) acted on once it has held 0.2 s, only on a change, the override lapsing after
RC_OVERRIDE_TIME back to the SITL radio's 1800 us (position 6). Measured 2026-12-25: the new
mode 0.19-0.31 s after the first override, STABILIZE again 3.2 s after the last one."""

import sys

from .consts import PX4_MAIN_AUTO, PX4_MAIN_OFFBOARD, PX4_MAIN_POSCTL, PX4_SUB_LOITER, PX4_SUB_RTL, now

STICK_OV = 0.30  # COM_RC_STICK_OV, 30 %
RC_LOSS_T = 0.5  # COM_RC_LOSS_T, s
HOLD_BEFORE_RTL_S = 5.0  # "Failsafe activated, entering Hold for 5 seconds"
RADIO_SWITCH_US = 1800  # the ArduCopter SITL radio's channel 5 (position 6)
SWITCH_DEBOUNCE_S = 0.2  # a new switch position acts once it has held this long


def switch_position(us):
    """ArduCopter's 6-position mode switch: 1..6 from the channel's microseconds."""
    for pos, upper in enumerate((1230, 1360, 1490, 1620, 1749), start=1):
        if us <= upper:
            return pos
    return 6


class Pilot:
    def on_MANUAL_CONTROL(self, m, addr):
        if self.ap or m.target not in (0, self.a.sysid):
            return
        # x, y, r in -1000..1000; z the throttle 0..1000 (its range is half: PX4 doubles it)
        sticks = (m.x / 1000.0, m.y / 1000.0, (m.z - 500) / 500.0, m.r / 1000.0)
        prev, self.sticks = self.sticks, sticks
        self.sticks_t = now()
        self.sticks_lost = None
        if prev is None or not self.armed:
            return
        moved = max(abs(a - b) for a, b in zip(sticks, prev)) > STICK_OV
        main = (self.mode >> 16) & 0xFF
        bit = {PX4_MAIN_AUTO: 1, PX4_MAIN_OFFBOARD: 2}.get(main, 0)
        override = int(self.params["COM_RC_OVERRIDE"][0])
        if moved and override & bit:
            self.set_mode_px4(PX4_MAIN_POSCTL, 0)
            self.statustext(6, "Pilot took over using sticks")
            sys.stderr.write("mock: pilot took over using sticks\n")
            self.pilot_events.append(dict(t=now(), event="sticks", custom_mode=self.mode))

    def on_RC_CHANNELS_OVERRIDE(self, m, addr):
        if not self.ap or m.get_srcSystem() != int(self.params["SYSID_MYGCS"][0]):
            return
        us = getattr(m, f"chan{int(self.params['FLTMODE_CH'][0])}_raw", 65535)
        if us == 65535:
            return  # UINT16_MAX: this channel is left as it is
        self.rc_override = None if us == 0 else (us, now())  # 0: back to the radio

    def rc_switch_update(self):
        """ArduPilot: the mode switch's position, acted on when it changes (debounced)."""
        if not self.ap:
            return
        t = now()
        ov = self.rc_override
        lapse = float(self.params["RC_OVERRIDE_TIME"][0])
        pos = switch_position(ov[0] if ov and t - ov[1] < lapse else RADIO_SWITCH_US)
        if pos == self.rc_position:
            self.rc_pending = None
            return
        pending = self.rc_pending
        if pending is None or pending[0] != pos:
            self.rc_pending = (pos, t)
            return
        if t - pending[1] < SWITCH_DEBOUNCE_S:
            return
        self.rc_position, self.rc_pending = pos, None
        mode = int(self.params[f"FLTMODE{pos}"][0])
        r = self.set_mode_ap(mode)
        sys.stderr.write(f"mock: RC mode switch position {pos} -> mode {mode}: result {r}\n")
        self.pilot_events.append(dict(t=t, event="rc_switch", position=pos, result=r,
                                      custom_mode=self.mode))

    def joystick_update(self):
        """PX4: the joystick's loss failsafe (NAV_RCL_ACT 2: Hold, then RTL)."""
        if self.ap or self.sticks is None:
            return
        t = now()
        if self.sticks_lost is None:
            if t - self.sticks_t > RC_LOSS_T and self.armed:
                self.sticks_lost, self.sticks_lost_t = "hold", t
                self.statustext(4, "Failsafe activated, entering Hold for 5 seconds")
                self.set_mode_px4(PX4_MAIN_AUTO, PX4_SUB_LOITER)
                self.pilot_events.append(dict(t=t, event="joystick_lost", custom_mode=self.mode))
        elif (self.sticks_lost == "hold" and t - self.sticks_lost_t > HOLD_BEFORE_RTL_S
              and self.mode == (PX4_MAIN_AUTO << 16) | (PX4_SUB_LOITER << 24)):
            self.sticks_lost = "rtl"
            self.statustext(4, "RTL HOME activated")
            self.set_mode_px4(PX4_MAIN_AUTO, PX4_SUB_RTL)

    def pilot_update(self):
        self.joystick_update()
        self.rc_switch_update()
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
