"""hardware.py and main.py on the host, with the fakes of `machine` and `micropython`."""
import importlib


def test_hardware_drives_pins_and_bump_interrupt_stops(fake_machine):
    from ergofw import bump, config
    hw_mod = importlib.import_module("ergofw.hardware")
    cfg = config.Config()
    hw = hw_mod.Hardware(cfg)
    hw.set_wheels(50.0, -100.0)
    assert hw.left.a.duty_u16() > 0 and hw.left.b.duty_u16() == 0
    # right motor is inverted in the default config: -100 mm/s drives its a input at full duty
    assert hw.right.a.duty_u16() == hw_mod.DUTY_MAX and hw.right.b.duty_u16() == 0
    mon = bump.BumpMonitor([0.6, -0.6], hw.stop_wheels)
    hw.attach_bumps(mon)
    pin = fake_machine.Pin.instances[cfg.bump_pins[1]]
    pin.press()
    assert mon.pending and hw.bump_pressed(1)
    for m in (hw.left, hw.right):
        assert m.a.duty_u16() == 0 and m.b.duty_u16() == 0
    tool = fake_machine.Pin.instances[cfg.tool_pin]
    hw.fire_tool(1000)
    assert tool.value() == 1
    hw.service(1000 + cfg.tool_pulse_ms - 1)
    assert tool.value() == 1
    hw.service(1000 + cfg.tool_pulse_ms)
    assert tool.value() == 0


def test_main_imports_and_builds_the_robot(fake_machine, tmp_path):
    from ergofw import config, executive, link, store
    import ergofw.main as fw_main  # noqa: F401  (imports cleanly on the host)
    hw_mod = importlib.import_module("ergofw.hardware")
    cfg = config.Config({"store_dir": str(tmp_path / "plans"), "log_dir": str(tmp_path)})
    hw = hw_mod.Hardware(cfg)
    st = store.PlanStore(cfg.store_dir, cfg.robot_id)
    exe = executive.Executive(cfg, st, hw, cfg.log_dir)
    hw.attach_bumps(exe.bumps)
    h = link.LinkHandler(cfg.robot_id, st, exe)
    from ergofw import protocol as P
    rid, pid = P.decode_hello_reply(h.handle(P.HELLO, P.encode_hello())[1])[2::3]
    assert rid == 1 and pid == ""



def test_board_reports_reset_cause_and_battery_through_the_divider(fake_machine, tmp_path):
    from ergofw import config, link, store
    from ergofw import protocol as P
    hw_mod = importlib.import_module("ergofw.hardware")
    assert hw_mod.Hardware(config.Config()).battery_mv() is None  # no battery pin configured
    hw = hw_mod.Hardware(config.Config({"battery_adc_pin": 9, "battery_divider": 2.0}))
    assert hw.battery_mv() == 2 * fake_machine.ADC.voltage_uv // 1000 == 3700
    assert hw.battery._atten == fake_machine.ADC.ATTN_11DB
    assert hw.reset_cause() == fake_machine.WDT_RESET
    h = link.LinkHandler(1, store.PlanStore(str(tmp_path), 1), board=hw)
    assert P.decode_hello_reply(h.handle(P.HELLO, b"")[1])[6][2:] == (fake_machine.WDT_RESET, 3700)


def test_the_cam_tool_on_its_pins_digital_or_pwm_and_either_index_polarity(fake_machine):
    from ergofw import config
    hw_mod = importlib.import_module("ergofw.hardware")
    # a digital cam motor, an index sensor that pulls low at the mark
    cfg = config.Config({"tool_driver": "cam", "tool_pin": 5, "cam_index_pin": 6, "cam_timeout_ms": 300})
    hw = hw_mod.Hardware(cfg)
    motor, index = fake_machine.Pin.instances[5], fake_machine.Pin.instances[6]
    assert motor.history == [0] and index.pull == fake_machine.Pin.PULL_UP
    assert index.trigger == fake_machine.Pin.IRQ_FALLING
    hw.fire_tool(1000)
    assert motor.value() == 1 and hw.cam.busy
    hw.fire_tool(1010)                      # one revolution at a time: no second start
    assert motor.history == [0, 1]
    index.drive(0)                          # the mark reaches the sensor: the tool struck
    assert motor.value() == 0 and hw.cam.impacts == 1 and not hw.cam.busy
    index.drive(1)
    hw.fire_tool(2000)
    hw.tool_off()                           # STOP mid-revolution: motor off, no jam, no impact
    assert motor.value() == 0 and not hw.cam.busy and not hw.cam.jammed and hw.cam.impacts == 1
    # a PWM cam motor at 60 %, an active-low driver (inverted PWM), a sensor that drives high
    fake_machine.Pin.instances.clear()
    cfg = config.Config({"tool_driver": "cam", "cam_motor_duty": 0.6, "tool_active_high": False,
                         "cam_index_active_low": False, "cam_index_pin": 9})
    hw = hw_mod.Hardware(cfg)
    pwm, index = hw.cam_motor.pwm, fake_machine.Pin.instances[9]
    assert pwm.invert and pwm.duty_u16() == 0 and pwm.freq() == cfg.pwm_freq_hz
    assert index.pull == fake_machine.Pin.PULL_DOWN and index.trigger == fake_machine.Pin.IRQ_RISING
    hw.fire_tool(0)
    assert pwm.duty_u16() == int(0.6 * 65535)
    index.drive(1)
    assert pwm.duty_u16() == 0 and hw.cam.impacts == 1


def test_the_pulse_tool_has_no_cam_and_a_bad_tool_driver_is_refused():
    from ergofw import config
    assert config.Config().tool_driver == "pulse"
    try:
        config.Config({"tool_driver": "solenoid"})
    except config.ConfigError as e:
        assert "'tool_driver': expected one of pulse, cam, found 'solenoid'" in str(e)
    else:
        raise AssertionError("tool_driver 'solenoid' accepted")
