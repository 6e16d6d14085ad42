//! Hands every field of a message to the MAC, in declaration order, little-endian, skipping
//! the tag. Built on the messages' own `Serialize` derive, so a field added to a message is
//! covered without anyone remembering to: there is no second list of fields to keep in step.

use serde::ser::{
    self, Impossible, Serialize, SerializeStruct, SerializeTuple, SerializeTupleStruct,
};
use std::fmt;

/// The name of the field that carries the tag in every sealed message.
pub const TAG_FIELD: &str = "auth_tag";

/// A message shape the feeder does not take (none of the contract's: they are fixed-size).
#[derive(Debug)]
pub struct Unsupported(&'static str);

impl fmt::Display for Unsupported {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "a message field of kind {} cannot be sealed", self.0)
    }
}

impl std::error::Error for Unsupported {}

impl ser::Error for Unsupported {
    fn custom<T: fmt::Display>(_: T) -> Self {
        Unsupported("custom")
    }
}

/// Feeds `msg`'s fields to `f`. Fails only for shapes no message of the contract has.
pub fn feed<T: Serialize + ?Sized>(msg: &T, f: &mut dyn FnMut(&[u8])) -> Result<(), Unsupported> {
    msg.serialize(Feeder { f })
}

struct Feeder<'a, 'f> {
    f: &'a mut (dyn FnMut(&[u8]) + 'f),
}

macro_rules! le {
    ($($name:ident: $ty:ty),*) => {
        $(fn $name(self, v: $ty) -> Result<(), Unsupported> {
            (self.f)(&v.to_le_bytes());
            Ok(())
        })*
    };
}

impl<'a, 'f> ser::Serializer for Feeder<'a, 'f> {
    type Ok = ();
    type Error = Unsupported;
    type SerializeSeq = Impossible<(), Unsupported>;
    type SerializeTuple = Self;
    type SerializeTupleStruct = Self;
    type SerializeTupleVariant = Impossible<(), Unsupported>;
    type SerializeMap = Impossible<(), Unsupported>;
    type SerializeStruct = Self;
    type SerializeStructVariant = Impossible<(), Unsupported>;

    le!(serialize_i8: i8, serialize_i16: i16, serialize_i32: i32, serialize_i64: i64,
        serialize_u8: u8, serialize_u16: u16, serialize_u32: u32, serialize_u64: u64,
        serialize_f32: f32, serialize_f64: f64);

    fn serialize_bool(self, v: bool) -> Result<(), Unsupported> {
        (self.f)(&[u8::from(v)]);
        Ok(())
    }
    fn serialize_char(self, _: char) -> Result<(), Unsupported> {
        Err(Unsupported("char"))
    }
    fn serialize_str(self, _: &str) -> Result<(), Unsupported> {
        Err(Unsupported("str"))
    }
    fn serialize_bytes(self, _: &[u8]) -> Result<(), Unsupported> {
        Err(Unsupported("bytes"))
    }
    fn serialize_none(self) -> Result<(), Unsupported> {
        Err(Unsupported("option"))
    }
    fn serialize_some<T: Serialize + ?Sized>(self, _: &T) -> Result<(), Unsupported> {
        Err(Unsupported("option"))
    }
    fn serialize_unit(self) -> Result<(), Unsupported> {
        Ok(())
    }
    fn serialize_unit_struct(self, _: &'static str) -> Result<(), Unsupported> {
        Ok(())
    }
    fn serialize_unit_variant(
        self,
        _: &'static str,
        _: u32,
        _: &'static str,
    ) -> Result<(), Unsupported> {
        Err(Unsupported("enum"))
    }
    fn serialize_newtype_struct<T: Serialize + ?Sized>(
        self,
        _: &'static str,
        v: &T,
    ) -> Result<(), Unsupported> {
        v.serialize(self)
    }
    fn serialize_newtype_variant<T: Serialize + ?Sized>(
        self,
        _: &'static str,
        _: u32,
        _: &'static str,
        _: &T,
    ) -> Result<(), Unsupported> {
        Err(Unsupported("enum"))
    }
    fn serialize_seq(self, _: Option<usize>) -> Result<Self::SerializeSeq, Unsupported> {
        Err(Unsupported("sequence"))
    }
    fn serialize_tuple(self, _: usize) -> Result<Self, Unsupported> {
        Ok(self)
    }
    fn serialize_tuple_struct(self, _: &'static str, _: usize) -> Result<Self, Unsupported> {
        Ok(self)
    }
    fn serialize_tuple_variant(
        self,
        _: &'static str,
        _: u32,
        _: &'static str,
        _: usize,
    ) -> Result<Self::SerializeTupleVariant, Unsupported> {
        Err(Unsupported("enum"))
    }
    fn serialize_map(self, _: Option<usize>) -> Result<Self::SerializeMap, Unsupported> {
        Err(Unsupported("map"))
    }
    fn serialize_struct(self, _: &'static str, _: usize) -> Result<Self, Unsupported> {
        Ok(self)
    }
    fn serialize_struct_variant(
        self,
        _: &'static str,
        _: u32,
        _: &'static str,
        _: usize,
    ) -> Result<Self::SerializeStructVariant, Unsupported> {
        Err(Unsupported("enum"))
    }
}

impl SerializeTuple for Feeder<'_, '_> {
    type Ok = ();
    type Error = Unsupported;
    fn serialize_element<T: Serialize + ?Sized>(&mut self, v: &T) -> Result<(), Unsupported> {
        v.serialize(Feeder { f: &mut *self.f })
    }
    fn end(self) -> Result<(), Unsupported> {
        Ok(())
    }
}

impl SerializeTupleStruct for Feeder<'_, '_> {
    type Ok = ();
    type Error = Unsupported;
    fn serialize_field<T: Serialize + ?Sized>(&mut self, v: &T) -> Result<(), Unsupported> {
        v.serialize(Feeder { f: &mut *self.f })
    }
    fn end(self) -> Result<(), Unsupported> {
        Ok(())
    }
}

impl SerializeStruct for Feeder<'_, '_> {
    type Ok = ();
    type Error = Unsupported;
    fn serialize_field<T: Serialize + ?Sized>(
        &mut self,
        key: &'static str,
        v: &T,
    ) -> Result<(), Unsupported> {
        if key == TAG_FIELD {
            return Ok(());
        }
        v.serialize(Feeder { f: &mut *self.f })
    }
    fn end(self) -> Result<(), Unsupported> {
        Ok(())
    }
}
