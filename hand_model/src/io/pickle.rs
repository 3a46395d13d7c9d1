//! A data-only pickle interpreter (protocols 0–4 opcodes that hold data, as Python 2 and 3 write
//! them) for the original MANO files.
//!
//! The stack machine builds values; it never runs code. A `GLOBAL` is accepted only when it is on
//! the allow-list of the classes a MANO pickle contains (numpy arrays and dtypes, chumpy `Ch` and
//! `Select`, scipy `csc_matrix`, builtin `set`), and "calling" one (`REDUCE`, `NEWOBJ`) only
//! records the class and its arguments in an [`Object`]; `BUILD` stores the state beside them.
//! Interpreting those objects as arrays is the job of `mano_pkl`.

use std::cell::RefCell;
use std::rc::Rc;

/// Why a pickle could not be read. `offset` is the byte position of the opcode.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PickleError {
    /// The stream ended inside an opcode or before `STOP`.
    #[error("truncated at byte {offset}")]
    Truncated {
        /// Where the missing bytes should have been.
        offset: usize,
    },
    /// An opcode this reader does not implement (or a byte that is no opcode).
    #[error("unsupported opcode 0x{opcode:02x} at byte {offset}")]
    UnsupportedOpcode {
        /// The byte.
        opcode: u8,
        /// Where.
        offset: usize,
    },
    /// A global outside the allow-list: the reader refuses to interpret it.
    #[error("global {module}.{name} at byte {offset} is not allowed (data-only reader)")]
    ForbiddenGlobal {
        /// Module name.
        module: String,
        /// Attribute name.
        name: String,
        /// Where.
        offset: usize,
    },
    /// The stack or memo is used inconsistently (pop from empty stack, missing mark, bad memo key,
    /// an operation on a value of the wrong kind).
    #[error("malformed pickle at byte {offset}: {why}")]
    Malformed {
        /// Where.
        offset: usize,
        /// What was wrong.
        why: String,
    },
}

/// A class the reader allows. Anything else is [`PickleError::ForbiddenGlobal`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Global {
    /// `numpy.core.multiarray._reconstruct` (also `numpy._core.multiarray`).
    NdarrayReconstruct,
    /// `numpy.ndarray`.
    Ndarray,
    /// `numpy.dtype`.
    Dtype,
    /// `numpy.core.multiarray.scalar`: a numpy scalar from (dtype, raw bytes).
    NumpyScalar,
    /// `chumpy.ch.Ch`.
    ChumpyCh,
    /// `chumpy.reordering.Select`.
    ChumpySelect,
    /// `scipy.sparse.csc.csc_matrix` (and `scipy.sparse._csc`).
    CscMatrix,
    /// `__builtin__.set` / `builtins.set`.
    Set,
    /// `copy_reg._reconstructor` / `copyreg._reconstructor` (protocol < 2 objects).
    Reconstructor,
    /// `__builtin__.object` / `builtins.object` (argument of `_reconstructor`).
    Object,
}

impl Global {
    fn lookup(module: &str, name: &str) -> Option<Self> {
        Some(match (module, name) {
            ("numpy.core.multiarray" | "numpy._core.multiarray", "_reconstruct") => Self::NdarrayReconstruct,
            ("numpy.core.multiarray" | "numpy._core.multiarray", "scalar") => Self::NumpyScalar,
            ("numpy", "ndarray") => Self::Ndarray,
            ("numpy", "dtype") => Self::Dtype,
            ("chumpy.ch", "Ch") => Self::ChumpyCh,
            ("chumpy.reordering", "Select") => Self::ChumpySelect,
            ("scipy.sparse.csc" | "scipy.sparse._csc", "csc_matrix") => Self::CscMatrix,
            ("__builtin__" | "builtins", "set") => Self::Set,
            ("copy_reg" | "copyreg", "_reconstructor") => Self::Reconstructor,
            ("__builtin__" | "builtins", "object") => Self::Object,
            _ => return None,
        })
    }
}

/// An instance of an allowed class: the class, its constructor arguments and its `BUILD` state.
#[derive(Debug)]
pub struct Object {
    /// The class (for `_reconstruct` and `_reconstructor`, the class named in the arguments).
    pub class: Global,
    /// Constructor arguments.
    pub args: Vec<Value>,
    /// State set by `BUILD` (`None` when never built).
    pub state: Option<Value>,
}

/// A pickled value. Containers and objects are shared (`Rc`), as in Python, because the memo
/// and `BUILD`/`SETITEMS` refer to the same instance.
#[derive(Debug, Clone)]
pub enum Value {
    /// `None`.
    None,
    /// `True` / `False`.
    Bool(bool),
    /// An integer that fits i64 (larger `LONG` values are an error).
    Int(i64),
    /// A float.
    Float(f64),
    /// A Python 2 `str` or Python 3 `bytes`.
    Bytes(Rc<Vec<u8>>),
    /// A unicode string.
    Str(Rc<String>),
    /// A tuple.
    Tuple(Rc<Vec<Value>>),
    /// A list (or the list given to `set`).
    List(Rc<RefCell<Vec<Value>>>),
    /// A dict, in insertion order.
    Dict(Rc<RefCell<Vec<(Value, Value)>>>),
    /// An allowed class, not yet instantiated.
    Global(Global),
    /// An instance of an allowed class.
    Object(Rc<RefCell<Object>>),
}

impl Value {
    /// The address of a mutable container or object (what a cycle would go through).
    fn container(&self) -> Option<usize> {
        match self {
            Value::List(l) => Some(Rc::as_ptr(l) as *const () as usize),
            Value::Dict(d) => Some(Rc::as_ptr(d) as *const () as usize),
            Value::Object(o) => Some(Rc::as_ptr(o) as *const () as usize),
            _ => None,
        }
    }

    /// Whether the container at address `target` is `self` or is reachable from it. Each
    /// container is visited once (`seen`), so shared sub-values cost nothing more.
    fn reaches(&self, target: usize, seen: &mut std::collections::HashSet<usize>) -> bool {
        if let Some(a) = self.container() {
            if a == target {
                return true;
            }
            if !seen.insert(a) {
                return false;
            }
        }
        match self {
            Value::Tuple(t) => t.iter().any(|v| v.reaches(target, seen)),
            Value::List(l) => l.borrow().iter().any(|v| v.reaches(target, seen)),
            Value::Dict(d) => d.borrow().iter().any(|(k, v)| k.reaches(target, seen) || v.reaches(target, seen)),
            Value::Object(o) => {
                let o = o.borrow();
                o.args.iter().any(|v| v.reaches(target, seen)) || o.state.as_ref().is_some_and(|v| v.reaches(target, seen))
            }
            _ => false,
        }
    }

    /// The bytes of a `Bytes` or `Str` value.
    pub fn as_bytes(&self) -> Option<&[u8]> {
        match self {
            Value::Bytes(b) => Some(b),
            Value::Str(s) => Some(s.as_bytes()),
            _ => None,
        }
    }
}

/// One entry of the VM stack: a value or a `MARK`.
enum Slot {
    Mark,
    Val(Value),
}

struct Machine<'a> {
    data: &'a [u8],
    pos: usize,
    op_at: usize,
    stack: Vec<Slot>,
    memo: std::collections::HashMap<u64, Value>,
}

/// Parses a whole pickle and returns the value left by `STOP`.
pub fn parse(data: &[u8]) -> Result<Value, PickleError> {
    let mut m = Machine { data, pos: 0, op_at: 0, stack: Vec::new(), memo: Default::default() };
    m.run()
}

impl<'a> Machine<'a> {
    fn malformed(&self, why: impl Into<String>) -> PickleError {
        PickleError::Malformed { offset: self.op_at, why: why.into() }
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], PickleError> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.data.len());
        let end = end.ok_or(PickleError::Truncated { offset: self.pos })?;
        let s = &self.data[self.pos..end];
        self.pos = end;
        Ok(s)
    }

    fn u8(&mut self) -> Result<u8, PickleError> {
        Ok(self.take(1)?[0])
    }

    fn le<const N: usize>(&mut self) -> Result<[u8; N], PickleError> {
        let mut b = [0u8; N];
        b.copy_from_slice(self.take(N)?);
        Ok(b)
    }

    fn line(&mut self) -> Result<&'a str, PickleError> {
        let rest = &self.data[self.pos..];
        let n = rest.iter().position(|&c| c == b'\n').ok_or(PickleError::Truncated { offset: self.data.len() })?;
        let s = std::str::from_utf8(&rest[..n]).map_err(|_| self.malformed("text line is not UTF-8"))?;
        self.pos += n + 1;
        Ok(s)
    }

    fn push(&mut self, v: Value) {
        self.stack.push(Slot::Val(v));
    }

    fn pop(&mut self) -> Result<Value, PickleError> {
        match self.stack.pop() {
            Some(Slot::Val(v)) => Ok(v),
            Some(Slot::Mark) => Err(self.malformed("unexpected MARK")),
            None => Err(self.malformed("pop from empty stack")),
        }
    }

    fn top(&self) -> Result<&Value, PickleError> {
        match self.stack.last() {
            Some(Slot::Val(v)) => Ok(v),
            _ => Err(self.malformed("no value on the stack")),
        }
    }

    fn pop_mark(&mut self) -> Result<Vec<Value>, PickleError> {
        let at = self.stack.iter().rposition(|s| matches!(s, Slot::Mark)).ok_or_else(|| self.malformed("no MARK"))?;
        let items = self.stack.split_off(at + 1);
        self.stack.pop();
        Ok(items.into_iter().filter_map(|s| if let Slot::Val(v) = s { Some(v) } else { None }).collect())
    }

    fn bytes_of_len(&mut self, n: usize) -> Result<Value, PickleError> {
        Ok(Value::Bytes(Rc::new(self.take(n)?.to_vec())))
    }

    fn unicode_of_len(&mut self, n: usize) -> Result<Value, PickleError> {
        let b = self.take(n)?;
        let s = std::str::from_utf8(b).map_err(|_| self.malformed("unicode string is not UTF-8"))?;
        Ok(Value::Str(Rc::new(s.to_owned())))
    }

    fn len_u32(&mut self) -> Result<usize, PickleError> {
        Ok(u32::from_le_bytes(self.le()?) as usize)
    }

    fn global(&mut self, module: &str, name: &str) -> Result<Value, PickleError> {
        Global::lookup(module, name).map(Value::Global).ok_or_else(|| PickleError::ForbiddenGlobal {
            module: module.to_owned(),
            name: name.to_owned(),
            offset: self.op_at,
        })
    }

    /// `REDUCE` / `NEWOBJ`: instantiate an allowed class (record it; run nothing).
    fn instantiate(&mut self, callable: Value, args: Value) -> Result<Value, PickleError> {
        let Value::Global(g) = callable else {
            return Err(self.malformed("call of a non-class value"));
        };
        let Value::Tuple(args) = args else {
            return Err(self.malformed("call arguments are not a tuple"));
        };
        let args: Vec<Value> = args.iter().cloned().collect();
        // _reconstruct(ndarray, shape, dtype) and _reconstructor(cls, base, state): the object's
        // class is the first argument.
        let class = match g {
            Global::NdarrayReconstruct => match args.first() {
                Some(Value::Global(Global::Ndarray)) => Global::Ndarray,
                _ => return Err(self.malformed("_reconstruct of something other than numpy.ndarray")),
            },
            Global::Reconstructor => match args.first() {
                Some(Value::Global(c)) => *c,
                _ => return Err(self.malformed("_reconstructor without a class")),
            },
            Global::Set => {
                let items = match args.first() {
                    Some(Value::List(l)) => l.borrow().clone(),
                    None => Vec::new(),
                    _ => return Err(self.malformed("set() of a non-list")),
                };
                return Ok(Value::List(Rc::new(RefCell::new(items))));
            }
            Global::Ndarray | Global::Object => return Err(self.malformed("direct call of ndarray/object")),
            other => other,
        };
        Ok(Value::Object(Rc::new(RefCell::new(Object { class, args, state: None }))))
    }

    fn memo_get(&self, key: u64) -> Result<Value, PickleError> {
        self.memo.get(&key).cloned().ok_or_else(|| self.malformed(format!("memo key {key} not set")))
    }

    fn memo_put(&mut self, key: u64) -> Result<(), PickleError> {
        let v = self.top()?.clone();
        self.memo.insert(key, v);
        Ok(())
    }

    fn set_items(&mut self, items: Vec<Value>) -> Result<(), PickleError> {
        if !items.len().is_multiple_of(2) {
            return Err(self.malformed("odd number of items for SETITEMS"));
        }
        let target = self.top()?.clone();
        let Value::Dict(d) = &target else {
            return Err(self.malformed("SETITEM(S) on a non-dict"));
        };
        self.refuse_cycle(&target, &items)?;
        let mut it = items.into_iter();
        while let (Some(k), Some(v)) = (it.next(), it.next()) {
            d.borrow_mut().push((k, v));
        }
        Ok(())
    }

    fn append(&mut self, items: Vec<Value>) -> Result<(), PickleError> {
        let target = self.top()?.clone();
        let Value::List(l) = &target else {
            return Err(self.malformed("APPEND(S) on a non-list"));
        };
        self.refuse_cycle(&target, &items)?;
        l.borrow_mut().extend(items);
        Ok(())
    }

    /// A container that would contain itself (a reference cycle: Python allows it, a data file
    /// never needs it, and shared `Rc`s would leak it) is refused.
    fn refuse_cycle(&self, target: &Value, added: &[Value]) -> Result<(), PickleError> {
        let Some(t) = target.container() else {
            return Ok(());
        };
        let mut seen = std::collections::HashSet::new();
        if added.iter().any(|v| v.reaches(t, &mut seen)) {
            return Err(self.malformed("a container that contains itself"));
        }
        Ok(())
    }

    fn run(&mut self) -> Result<Value, PickleError> {
        loop {
            self.op_at = self.pos;
            let op = self.u8()?;
            match op {
                0x80 => {
                    let proto = self.u8()?;
                    if proto > 5 {
                        return Err(self.malformed(format!("protocol {proto}")));
                    }
                }
                0x95 => {
                    self.take(8)?; // FRAME: a length hint only
                }
                b'.' => return self.pop(),
                b'(' => self.stack.push(Slot::Mark),
                b'0' => {
                    self.pop()?;
                }
                b'2' => {
                    let v = self.top()?.clone();
                    self.push(v);
                }
                b'1' => {
                    self.pop_mark()?;
                }
                b'N' => self.push(Value::None),
                0x88 => self.push(Value::Bool(true)),
                0x89 => self.push(Value::Bool(false)),
                b'K' => {
                    let v = self.u8()?;
                    self.push(Value::Int(v as i64));
                }
                b'M' => {
                    let v = u16::from_le_bytes(self.le()?);
                    self.push(Value::Int(v as i64));
                }
                b'J' => {
                    let v = i32::from_le_bytes(self.le()?);
                    self.push(Value::Int(v as i64));
                }
                0x8a | 0x8b => {
                    let n = if op == 0x8a { self.u8()? as usize } else { self.len_u32()? };
                    let b = self.take(n)?;
                    if n > 8 {
                        return Err(self.malformed(format!("integer of {n} bytes")));
                    }
                    let mut buf = [if b.last().is_some_and(|&x| x & 0x80 != 0) { 0xff } else { 0 }; 8];
                    buf[..n].copy_from_slice(b);
                    self.push(Value::Int(i64::from_le_bytes(buf)));
                }
                b'I' | b'L' => {
                    let s = self.line()?.trim_end_matches('L');
                    let v = match s {
                        "00" => Value::Bool(false),
                        "01" => Value::Bool(true),
                        _ => Value::Int(s.parse().map_err(|_| self.malformed(format!("integer {s:?}")))?),
                    };
                    self.push(v);
                }
                b'G' => {
                    let v = f64::from_be_bytes(self.le()?);
                    self.push(Value::Float(v));
                }
                b'F' => {
                    let s = self.line()?;
                    let v = s.trim().parse().map_err(|_| self.malformed(format!("float {s:?}")))?;
                    self.push(Value::Float(v));
                }
                b'U' => {
                    let n = self.u8()? as usize;
                    let v = self.bytes_of_len(n)?;
                    self.push(v);
                }
                b'T' => {
                    let n = self.len_u32()?;
                    let v = self.bytes_of_len(n)?;
                    self.push(v);
                }
                b'C' => {
                    let n = self.u8()? as usize;
                    let v = self.bytes_of_len(n)?;
                    self.push(v);
                }
                b'B' => {
                    let n = self.len_u32()?;
                    let v = self.bytes_of_len(n)?;
                    self.push(v);
                }
                0x8c => {
                    let n = self.u8()? as usize;
                    let v = self.unicode_of_len(n)?;
                    self.push(v);
                }
                b'X' => {
                    let n = self.len_u32()?;
                    let v = self.unicode_of_len(n)?;
                    self.push(v);
                }
                b')' => self.push(Value::Tuple(Rc::new(Vec::new()))),
                b't' => {
                    let items = self.pop_mark()?;
                    self.push(Value::Tuple(Rc::new(items)));
                }
                0x85..=0x87 => {
                    let n = (op - 0x84) as usize;
                    let mut items = Vec::with_capacity(n);
                    for _ in 0..n {
                        items.push(self.pop()?);
                    }
                    items.reverse();
                    self.push(Value::Tuple(Rc::new(items)));
                }
                b']' => self.push(Value::List(Rc::new(RefCell::new(Vec::new())))),
                b'l' => {
                    let items = self.pop_mark()?;
                    self.push(Value::List(Rc::new(RefCell::new(items))));
                }
                b'}' => self.push(Value::Dict(Rc::new(RefCell::new(Vec::new())))),
                b'd' => {
                    let items = self.pop_mark()?;
                    self.push(Value::Dict(Rc::new(RefCell::new(Vec::new()))));
                    self.set_items(items)?;
                }
                b'a' => {
                    let v = self.pop()?;
                    self.append(vec![v])?;
                }
                b'e' => {
                    let items = self.pop_mark()?;
                    self.append(items)?;
                }
                b's' => {
                    let v = self.pop()?;
                    let k = self.pop()?;
                    self.set_items(vec![k, v])?;
                }
                b'u' => {
                    let items = self.pop_mark()?;
                    self.set_items(items)?;
                }
                b'q' => {
                    let k = self.u8()? as u64;
                    self.memo_put(k)?;
                }
                b'r' => {
                    let k = self.len_u32()? as u64;
                    self.memo_put(k)?;
                }
                b'p' => {
                    let s = self.line()?;
                    let k = s.parse().map_err(|_| self.malformed(format!("memo key {s:?}")))?;
                    self.memo_put(k)?;
                }
                0x94 => {
                    let k = self.memo.len() as u64;
                    self.memo_put(k)?;
                }
                b'h' => {
                    let k = self.u8()? as u64;
                    let v = self.memo_get(k)?;
                    self.push(v);
                }
                b'j' => {
                    let k = self.len_u32()? as u64;
                    let v = self.memo_get(k)?;
                    self.push(v);
                }
                b'g' => {
                    let s = self.line()?;
                    let k = s.parse().map_err(|_| self.malformed(format!("memo key {s:?}")))?;
                    let v = self.memo_get(k)?;
                    self.push(v);
                }
                b'c' => {
                    let module = self.line()?;
                    let name = self.line()?;
                    let v = self.global(module, name)?;
                    self.push(v);
                }
                0x93 => {
                    let name = self.pop()?;
                    let module = self.pop()?;
                    let (Some(m), Some(n)) = (module.as_bytes(), name.as_bytes()) else {
                        return Err(self.malformed("STACK_GLOBAL of non-strings"));
                    };
                    let (m, n) = (String::from_utf8_lossy(m).into_owned(), String::from_utf8_lossy(n).into_owned());
                    let v = self.global(&m, &n)?;
                    self.push(v);
                }
                b'R' | 0x81 => {
                    let args = self.pop()?;
                    let callable = self.pop()?;
                    let v = self.instantiate(callable, args)?;
                    self.push(v);
                }
                b'b' => {
                    let state = self.pop()?;
                    let target = self.top()?.clone();
                    let Value::Object(o) = &target else {
                        return Err(self.malformed("BUILD on a non-object"));
                    };
                    self.refuse_cycle(&target, std::slice::from_ref(&state))?;
                    o.borrow_mut().state = Some(state);
                }
                _ => return Err(PickleError::UnsupportedOpcode { opcode: op, offset: self.op_at }),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_a_small_protocol2_dict() {
        // {'a': (1, 2.5, 'xy'), 'b': [True, None]} as Python 2 protocol 2 writes it.
        let mut p = vec![0x80, 2, b'}', b'q', 0, b'(', b'U', 1, b'a', b'K', 1, b'G'];
        p.extend(2.5f64.to_be_bytes());
        p.extend([b'U', 2, b'x', b'y', 0x87, b'U', 1, b'b', b']', b'(', 0x88, b'N', b'e', b'u', b'.']);
        let v = parse(&p).unwrap();
        let Value::Dict(d) = v else { panic!("not a dict") };
        let d = d.borrow();
        assert_eq!(d.len(), 2);
        let Value::Tuple(t) = &d[0].1 else { panic!() };
        assert!(matches!(t[0], Value::Int(1)));
        assert!(matches!(t[1], Value::Float(x) if x == 2.5));
        let Value::List(l) = &d[1].1 else { panic!() };
        assert_eq!(l.borrow().len(), 2);
    }

    #[test]
    fn refuses_globals_outside_the_allow_list() {
        let p = b"\x80\x02cos\nsystem\nq\x00.";
        assert!(
            matches!(parse(p), Err(PickleError::ForbiddenGlobal { ref module, ref name, offset: 2 }) if module == "os" && name == "system")
        );
    }

    #[test]
    fn reports_truncation_and_bad_opcodes() {
        assert!(matches!(parse(b"\x80\x02}q\x00(U\x05ab"), Err(PickleError::Truncated { .. })));
        assert!(matches!(parse(b"\x80\x02}"), Err(PickleError::Truncated { offset: 3 })));
        assert!(matches!(parse(b"\x80\x02\xff"), Err(PickleError::UnsupportedOpcode { opcode: 0xff, offset: 2 })));
        assert!(matches!(parse(b"\x80\x02h\x07."), Err(PickleError::Malformed { .. })));
        assert!(matches!(parse(b"\x80\x02t."), Err(PickleError::Malformed { .. })));
    }

    /// A list appended into itself, a dict holding itself and an object built with itself as
    /// its state are refused (found by fuzzing: such cycles of `Rc`s leaked); a list shared by
    /// two others through the memo is not a cycle.
    #[test]
    fn a_container_that_contains_itself_is_refused() {
        let cycle =
            |e: Result<Value, PickleError>| matches!(e, Err(PickleError::Malformed { ref why, .. }) if why.contains("contains itself"));
        assert!(cycle(parse(b"\x80\x02]q\x00h\x00a.")), "list");
        assert!(cycle(parse(b"\x80\x02]q\x00]q\x01h\x00aa.")), "through another list");
        assert!(cycle(parse(b"\x80\x02}q\x00U\x01kh\x00s.")), "dict");
        let Value::List(l) = parse(b"\x80\x02]q\x00(h\x00h\x00l.").unwrap() else { panic!("not a list") };
        assert_eq!(l.borrow().len(), 2, "one list twice in another is fine");
    }
}
