"""Running AS programs: expressions, strings, control flow, CALL, tasks, timers, signals,
and runtime errors with file, line, statement and values (as_lang.runtime)."""

import time

import pytest
from as_robot import main_program, robot_interpreter

from sim_cell.as_lang import parse
from sim_cell.as_lang.builtins import decode, format_value, val
from sim_cell.as_lang.errors import ASError
from sim_cell.as_lang.runtime import Interpreter
from support import wait_until


def run(text: str, extra: str = "", timeout: float = 5.0, profile: str = "d71"
        ) -> Interpreter:
    interp = Interpreter(parse(".PROGRAM main()\n" + text + "\n.END\n" + extra, "t.as",
                               profile), output=lambda s: None)
    task = interp.execute("main")
    task.thread.join(timeout)
    assert not task.running(), "program did not end"
    return interp


def ok(text: str, extra: str = "", profile: str = "d71") -> Interpreter:
    interp = run(text, extra, profile=profile)
    assert not interp.errors, interp.errors
    return interp


def failed(text: str, extra: str = "") -> ASError:
    interp = run(text, extra)
    assert len(interp.errors) == 1
    return interp.errors[0]


def test_arithmetic_and_precedence():
    it = ok("  a = 1 + 2 * 3 ^ 2\n  b = -2 ^ 2\n  c = 7 MOD 3\n  d = (1 + 2) * 3\n"
            "  e = 10 / 4\n  f = 6 BAND 3\n  g = 6 BOR 1\n  h = COM 0")
    assert [it.get(n) for n in "abcdefgh"] == [19, -4, 1, 9, 2.5, 2, 7, -1]


def test_logic_true_is_minus_one():
    it = ok("  a = 1 < 2\n  b = NOT (1 < 2)\n  c = 1 < 2 AND 3 > 4\n  d = TRUE OR FALSE\n"
            "  e = 1 XOR 0\n  f = ON")
    assert [it.get(n) for n in "abcdef"] == [-1, 0, 0, -1, -1, -1]


def test_string_functions():
    it = ok("""
  $a = $MID("000123 -00045 ", 8, 6)
  b = VAL($a)
  c = VAL($MID("000123 ", 1, 6))
  $d = $LEFT("abcdef", 2) + $RIGHT("abcdef", 3)
  e = LEN($d)
  f = INSTR("abcabc", "ca")
  g = INSTR(4, "abcabc", "a")
  h = ASC("A")
  $i = $CHR(66) + $SPACE(2) + "x"
  $j = $ENCODE(/I6, 42) + "|" + $ENCODE(/F7.2, -3.14159) + "|" + $ENCODE(12, " ", 0.5)
  $k = $MID("abc", 5)
  m = INT(-2.7) + ABS(-3) + SQRT(16) + ROUND(2.5)""")
    assert it.get("$a") == "-00045" and it.get("b") == -45 and it.get("c") == 123
    assert it.get("$d") == "abdef" and it.get("e") == 5
    assert it.get("f") == 3 and it.get("g") == 4 and it.get("h") == 65
    assert it.get("$i") == "B  x"
    assert it.get("$j") == "    42|  -3.14|12 0.5"
    assert it.get("$k") == ""
    assert it.get("m") == -2 + 3 + 4 + 3


def test_decode_consumes_the_source_variable():
    it = ok('  $s = "12,34"\n  $a = $DECODE($s, ",", 0)\n  $b = $DECODE($s, ",", 1)\n'
            '  $c = $DECODE($s, ",", 0)')
    assert (it.get("$a"), it.get("$b"), it.get("$c"), it.get("$s")) == ("12", ",", "34", "")


def test_trig_in_degrees():
    it = ok("  a = SIN(30)\n  b = COS(60)\n  c = ATAN2(1, 1)")
    assert it.get("a") == pytest.approx(0.5)
    assert it.get("b") == pytest.approx(0.5)
    assert it.get("c") == pytest.approx(45)


def test_control_flow_loops_case_goto():
    it = ok("""
  s = 0
  FOR .i = 1 TO 10 STEP 2
    s = s + .i
  END
  n = 0
  WHILE n < 3 DO
    n = n + 1
  END
  DO
    n = n + 10
  UNTIL n > 30
  CASE n OF
    VALUE 1, 2:
      k = 1
    VALUE 33:
      k = 33
    ANY :
      k = -1
  END
  SCASE "b" OF
    SVALUE "a":
      q = 1
    SVALUE "b", "c":
      q = 2
  END
  g = 0
5 g = g + 1
  IF g < 4 GOTO 5
  FOR .j = 1 TO 100
    IF .j == 7 THEN
      GOTO out
    END
  END
out:
  last = .j""")
    assert it.get("s") == 25 and it.get("n") == 33 and it.get("k") == 33
    assert it.get("q") == 2 and it.get("g") == 4 and it.get("last") == 7


def test_if_elseif_else():
    it = ok("""
  FOR .x = 1 TO 3
    IF .x == 1 THEN
      r[.x] = 10
    ELSEIF .x == 2 THEN
      r[.x] = 20
    ELSE
      r[.x] = 30
    END
  END""", profile="e")
    assert [it.get("r", i) for i in (1, 2, 3)] == [10, 20, 30]


def test_call_passes_variables_by_reference_and_expressions_by_value():
    it = ok("""
  a = 1
  $b = "x"
  buf[1] = 5
  buf[2] = 6
  CALL sub(a, $b, 3 + 4, buf[])
  CALL sub2(buf[2])""", """.PROGRAM sub(.r, .$s, .v, .arr[])
  .r = .r + .v
  .$s = .$s + "y"
  .arr[1] = .arr[1] + .arr[2]
  .v = 0
.END
.PROGRAM sub2(.e)
  .e = 99
  RETURN
  .e = 100
.END
""")
    assert it.get("a") == 8 and it.get("$b") == "xy"
    assert it.get("buf", 1) == 11 and it.get("buf", 2) == 99


def test_locals_are_per_call():
    it = ok("  .x = 1\n  CALL sub\n  y = .x", ".PROGRAM sub()\n  .x = 2\n.END\n")
    assert it.get("y") == 1


def test_undefined_variable_is_an_error_with_line_and_statement():
    err = failed("  a = 1\n  b = a + nosuch")
    assert "variable nosuch is not defined" in str(err)
    assert (err.file, err.line) == ("t.as", 3)
    assert "b = a + nosuch" in err.statement


def test_undefined_array_element_names_the_index():
    err = failed("  x[1] = 1\n  y = x[2]")
    assert "x[2] is not defined" in str(err)


@pytest.mark.parametrize("text, message", [
    ('  $s = "a" + 1', "+ of a string and a real"),
    ('  a = "x"', "cannot assign a string to the real variable a"),
    ('  $s = 1 + 2', "cannot assign a real to the string variable $s"),
    ('  IF "x" THEN\n  END', "a number is needed here, not a string"),
    ('  IF $s == 1 THEN\n  END', "cannot compare a string with a real"),
    ('  a = NOT "x"', "NOT needs a number"),
])
def test_type_errors_are_found_when_the_program_loads(text, message):
    with pytest.raises(ASError) as info:
        Interpreter(parse(".PROGRAM main()\n" + text + "\n.END\n", "t.as"))
    assert message in str(info.value)
    assert info.value.line == 2


@pytest.mark.parametrize("text, message", [
    ("  a = 1 / 0", "division by zero"),
    ("  b = 0\n  a = 1 / b", "division by zero"),
    ("  a = SQRT(-1)", "negative"),
    ('  $s = $MID("abc", 0, 1)', "position 0 < 1"),
    ("  a = x[-1]", "not an integer in 0..9999"),
    ("  x[1.5] = 1", "not an integer in 0..9999"),
    ("  TWAIT -1", "TWAIT needs"),
    ("  a = 10 ^ 400", "overflow"),
])
def test_runtime_errors(text, message):
    err = failed(text)
    assert message in str(err)
    assert err.line == text.count("\n") + 2


def test_string_longer_than_255_is_an_error_with_values():
    err = failed('  $s = $SPACE(200)\n  $s = $s + $s')
    assert "exceeds the AS limit of 255" in str(err)
    assert err.line == 3 and "start" in err.values


def test_error_stops_only_its_task():
    it = Interpreter(parse("""
.PROGRAM main()
  PCEXECUTE 2: worker
  TWAIT 0.05
  a = nosuch
.END
.PROGRAM worker()
  n = 0
  WHILE TRUE DO
    n = n + 1
    TWAIT 0.01
  END
.END
""", "t.as"), output=lambda s: None)
    it.execute("main").thread.join(3)
    assert len(it.errors) == 1 and it.errors[0].line == 5
    assert it.running(2)
    before = it.get("n")
    assert wait_until(lambda: it.get("n") > before + 2, 2.0)
    it.stop()
    assert not it.running(2)


def test_pc_tasks_run_concurrently_and_share_globals():
    it = Interpreter(parse("""
.PROGRAM main()
  flag = 0
  got = 0
  PCEXECUTE 1: producer
  PCEXECUTE 2: consumer
  WAIT got == 1
.END
.PROGRAM producer()
  TWAIT 0.05
  flag = 1
.END
.PROGRAM consumer()
  WAIT flag == 1
  got = 1
.END
""", "t.as"), output=lambda s: None)
    t0 = time.monotonic()
    it.execute("main").thread.join(3)
    assert not it.errors
    assert it.get("got") == 1
    assert time.monotonic() - t0 >= 0.05
    it.stop()


def test_starting_a_running_task_is_an_error():
    it = Interpreter(parse("""
.PROGRAM main()
  PCEXECUTE 1: forever
  PCEXECUTE 1: forever
.END
.PROGRAM forever()
  WHILE TRUE DO
    TWAIT 0.01
  END
.END
""", "t.as"), output=lambda s: None)
    it.execute("main").thread.join(3)
    assert "already running" in str(it.errors[0]) and it.errors[0].line == 4
    it.stop()


def test_pcabort_stops_another_task_and_halt_ends_quietly():
    it = Interpreter(parse("""
.PROGRAM main()
  PCEXECUTE 3: forever
  TWAIT 0.05
  a0 = TASK(1003)
  PCABORT 3:
  WHILE TASK(1003) == 1 DO
    TWAIT 0.01
  END
  a = TASK(1003)
  HALT
  b = 1
.END
.PROGRAM forever()
  WHILE TRUE DO
    x = 1
  END
.END
""", "t.as"), output=lambda s: None)
    it.execute("main").thread.join(3)
    assert not it.errors
    assert it.get("a0") == 1 and it.get("a") == 0
    assert "b" not in it.vals


def test_busy_loop_does_not_starve_other_tasks():
    it = Interpreter(parse("""
.PROGRAM spin()
  WHILE TRUE DO
    s = 1
  END
.END
.PROGRAM ticker()
  FOR .i = 1 TO 20
    TWAIT 0.005
    ticks = .i
  END
.END
""", "t.as"), output=lambda s: None)
    it.pcexecute("spin", 1)
    t = it.pcexecute("ticker", 2)
    t.thread.join(3)
    assert it.get("ticks") == 20
    it.stop()


def test_timers_and_twait():
    it = ok("  TIMER 1 = 0\n  TWAIT 0.1\n  t = TIMER(1)\n  TIMER 2 = 5\n  u = TIMER(2)")
    assert 0.09 <= it.get("t") < 1.0
    assert 5.0 <= it.get("u") < 5.5


def test_signals_sig_swait_bits():
    it = ok("""
  SIGNAL 2001, -2002, 3
  a = SIG(2001)
  b = SIG(-2002)
  c = SIG(2001, 2002)
  BITS 2010, 4 = 5
  d = BITS(2010, 4)
  SWAIT 2001, -2002""")
    assert (it.get("a"), it.get("b"), it.get("c"), it.get("d")) == (-1, -1, 0, 5)


def test_input_signals_cannot_be_set():
    assert "is an input" in str(failed("  SIGNAL 1001"))


def test_print_output():
    lines = []
    it = Interpreter(parse('.PROGRAM main()\n  PRINT "v=", 3, " ", /F5.1, 2.25\n'
                           '  PRINT 0: "dev"\n.END\n', "t.as"), output=lines.append)
    it.execute("main").thread.join(2)
    assert lines == ["v=3   2.2", "dev"] or lines == ["v=3   2.3", "dev"]


def test_data_sections_initialise_globals():
    it = ok("  b = a + lim[1]\n  $c = $name", """.REALS
  a = 1
  lim[1] = -160
.END
.STRINGS
  $name = "ffcell"
.END
""")
    assert it.get("b") == -159 and it.get("$c") == "ffcell"


def test_helpers():
    assert val("  -00123 ") == -123 and val("abc") == 0 and val("12x") == 12
    assert decode("ab,cd", ",", 0) == ("ab", ",cd")
    assert format_value(3.0, "D") == "3"


def test_case_without_a_match_and_without_any_continues():
    it = ok("  k = 0\n  CASE 7 OF\n    VALUE 1:\n      k = 1\n  END\n  after = 1")
    assert it.get("k") == 0 and it.get("after") == 1


def test_pulse_sets_a_signal_for_a_while():
    it = ok("  PULSE 2005, 0.1\n  a = SIG(2005)")
    assert it.get("a") == -1
    assert wait_until(lambda: not it.signal(2005), 1.0)


def test_call_nesting_is_limited_with_the_line():
    err = failed("  CALL deep", ".PROGRAM deep()\n  CALL deep\n.END\n")
    assert "CALL nesting deeper than 20" in str(err) and err.line == 5


def test_mc_execute_starts_the_robot_program_from_a_pc_task():
    it = Interpreter(parse(".PROGRAM pc()\n  MC EXECUTE robot\n.END\n"
                           ".PROGRAM robot()\n  done = 1\n.END\n", "t.as"),
                     output=lambda s: None)
    it.pcexecute("pc", 1).thread.join(2)
    assert wait_until(lambda: "done" in it.vals, 2.0) and not it.errors


def test_error_in_a_run_of_assignments_names_its_own_line():
    err = failed("  a = 1\n  b = 2\n  c = a + b\n  d = c / (b - 2)\n  e = 5")
    assert "division by zero" in str(err)
    assert err.line == 5 and "d = c / (b - 2)" in err.statement


def test_string_edge_cases():
    it = ok('  a = ASC("")\n  b = INSTR("abc", "")\n  $c = $LEFT("abc", 0)\n'
            '  $d = $RIGHT("abc", 5)\n  e = VAL("")')
    assert (it.get("a"), it.get("b"), it.get("$c"), it.get("$d"), it.get("e")) == \
        (-1, 1, "", "abc", 0)


def test_existreal_tells_whether_a_real_variable_exists():
    it = ok('  a = 1\n  b[2] = 3\n  $s = "x"\n  x1 = EXISTREAL("a")\n  x2 = EXISTREAL("nosuch")\n'
            '  x3 = EXISTREAL("b[2]")\n  x4 = EXISTREAL("b[1]")\n  x5 = EXISTREAL("$s")')
    assert [it.get(f"x{k}") for k in range(1, 6)] == [-1, 0, -1, 0, 0]


def test_motor_power_lost_mid_move_stops_the_robot_program():
    it, robot = robot_interpreter(main_program(
        "  SPEED 5 ALWAYS\n  JMOVE #PPOINT(60, 20, -70, 0, -90, 0)\n  BREAK\n  done = 1"))
    task = it.execute("main")
    assert wait_until(robot.moving, 2.0)
    robot.set_motor_power(False)
    task.thread.join(3)
    assert "motor power went off" in str(it.errors[0]) and it.errors[0].line == 4
    assert "done" not in it.vals and not robot.moving()
