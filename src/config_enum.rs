//! The names of config values: one spelling for the CLI, TOML and JSON, errors, snapshot
//! metadata and the sweep store.
//!
//! Each config enum (algorithm, learner, IGOAL mode, adversary kind, anti-goal, encoding,
//! physics backend, relabelling strategy, mix-in ramp, target update, loss, trial status,
//! network head, and CLEVR-Play's sphere colours and relations) derives
//! every use of its names from strum's `serialize_all` spelling: `Display`,
//! `FromStr` (its error from [`ConfigName::unknown`], naming the parameter and listing the
//! valid names), `&'static str` ([`ConfigName::name`]) and the variant list
//! ([`ConfigName::all`]); serde goes through `Display` and `FromStr`
//! (serde_with's `SerializeDisplay` and `DeserializeFromStr`), so TOML, JSON and the CLI
//! cannot disagree. Enums with a payload (`env::Adversary`'s `snapshot:FILE`,
//! `replay::MixIn`'s number) keep a parser of their own over the derived names of their
//! unit variants.
//!
//! ```
//! use igoal::algo::Algo;
//! use igoal::config_enum::ConfigName;
//!
//! assert_eq!("cher-rnd".parse::<Algo>()?, Algo::CherRnd);
//! assert_eq!(Algo::CherRnd.to_string(), "cher-rnd");
//! assert_eq!(Algo::CherRnd.name(), "cher-rnd");
//! assert_eq!(Algo::all().len(), 3);
//! let error = "sac".parse::<Algo>().unwrap_err().to_string();
//! assert!(error.contains("her, eher, cher-rnd"), "{error}");
//! # Ok::<(), igoal::Error>(())
//! ```

use crate::error::Error;

/// Declares a config enum whose names come from one strum derive: `Clone, Copy, Debug,
/// PartialEq, Eq`, strum's `Display`, `FromStr`, `&'static str` and variant lists in the
/// spelling `#[names = "lowercase" | "kebab-case" | ...]` (strum's `serialize_all`), and
/// serde through `Display` / `FromStr`. `FromStr`'s error is [`ConfigName::unknown`], so
/// the module must `use crate::config_enum::ConfigName` and implement it (its `PARAMETER`).
/// Further derives go after `#[names]`.
macro_rules! config_enum {
    (
        $(#[doc = $doc:literal])*
        #[names = $case:literal]
        $(#[$attr:meta])*
        $vis:vis enum $name:ident { $($body:tt)* }
    ) => {
        $(#[doc = $doc])*
        #[derive(
            Clone,
            Copy,
            Debug,
            PartialEq,
            Eq,
            strum::Display,
            strum::EnumString,
            strum::IntoStaticStr,
            strum::VariantArray,
            strum::VariantNames,
            serde_with::SerializeDisplay,
            serde_with::DeserializeFromStr,
        )]
        #[strum(
            serialize_all = $case,
            parse_err_ty = $crate::error::Error,
            parse_err_fn = Self::unknown
        )]
        $(#[$attr])*
        $vis enum $name { $($body)* }
    };
}
pub(crate) use config_enum;

/// Whether `value` is its type's default: serde's `skip_serializing_if` for the config
/// fields added after configs were first written, so that a config at the default leaves
/// them out and reads (and hashes) as it did before they existed.
pub fn is_default<T: Default + PartialEq>(value: &T) -> bool {
    *value == T::default()
}

/// A config enum whose names come from one strum derive (see the module docs).
pub trait ConfigName:
    Copy + Into<&'static str> + strum::VariantArray + strum::VariantNames + 'static
{
    /// The parameter errors name, e.g. `algo` or `igoal.mode`.
    const PARAMETER: &'static str;

    /// The name written in configs, on the command line and in errors.
    fn name(self) -> &'static str {
        self.into()
    }

    /// Every variant, in declaration order.
    fn all() -> &'static [Self] {
        <Self as strum::VariantArray>::VARIANTS
    }

    /// The error for `text`, which names no variant (the derived `FromStr`'s error).
    fn unknown(text: &str) -> Error {
        not_one_of::<Self>(text)
    }
}

/// The error for a name that is none of `T`'s: it lists the valid ones.
pub fn not_one_of<T: ConfigName>(text: &str) -> Error {
    let names = <T as strum::VariantNames>::VARIANTS.join(", ");
    Error::parameter(T::PARAMETER, format!("`{text}` is not one of {names}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every name round-trips through `FromStr`, `Display`, JSON and TOML, names no other
    /// variant, and an unknown name is an error naming the parameter and listing them all.
    fn check<T>()
    where
        T: ConfigName
            + std::fmt::Debug
            + PartialEq
            + std::fmt::Display
            + std::str::FromStr<Err = Error>
            + serde::Serialize
            + serde::de::DeserializeOwned,
    {
        let names = <T as strum::VariantNames>::VARIANTS;
        assert_eq!(names.len(), T::all().len());
        for (&variant, &name) in T::all().iter().zip(names) {
            assert_eq!(variant.name(), name);
            assert_eq!(variant.to_string(), name);
            assert_eq!(name.parse::<T>().unwrap(), variant);
            let json = serde_json::to_string(&variant).unwrap();
            assert_eq!(json, format!("\"{name}\""));
            assert_eq!(serde_json::from_str::<T>(&json).unwrap(), variant);
            let toml = toml::to_string(&Table { value: variant }).unwrap();
            assert_eq!(toml.trim(), format!("value = \"{name}\""));
            assert_eq!(toml::from_str::<Table<T>>(&toml).unwrap().value, variant);
        }
        let error = "no-such-name".parse::<T>().unwrap_err().to_string();
        assert!(error.contains(T::PARAMETER), "{error}");
        assert!(error.contains(&names.join(", ")), "{error}");
        let error = toml::from_str::<Table<T>>("value = \"no-such-name\"")
            .err()
            .unwrap()
            .to_string();
        assert!(error.contains(&names.join(", ")), "{error}");
    }

    #[derive(serde::Serialize, serde::Deserialize)]
    struct Table<T> {
        value: T,
    }

    #[test]
    fn every_config_enum_spells_its_names_one_way() {
        check::<crate::algo::Algo>();
        check::<crate::algo::AlgoName>();
        check::<crate::algo::Learner>();
        check::<crate::algo::IgoalMode>();
        check::<crate::algo::LossKind>();
        check::<crate::algo::TargetUpdate>();
        check::<crate::env::AdversaryKind>();
        check::<crate::env::AntiGoal>();
        check::<crate::env::Encoding>();
        check::<crate::replay::GoalStrategy>();
        check::<crate::replay::Ramp>();
        check::<crate::nn::Head>();
        check::<crate::nn::Initialization>();
        #[cfg(feature = "python")]
        check::<crate::physics::Backend>();
        #[cfg(feature = "python")]
        check::<crate::env::language::Color>();
        #[cfg(feature = "python")]
        check::<crate::env::language::Relation>();
        #[cfg(feature = "sweep")]
        check::<crate::sweep::TrialStatus>();
    }

    #[test]
    fn aliases_parse_and_special_cases_explain_themselves() {
        use crate::algo::Algo;
        use crate::env::Encoding;
        assert_eq!("onehot".parse::<Encoding>().unwrap(), Encoding::OneHot);
        assert_eq!(Encoding::OneHot.to_string(), "one-hot");
        let error = "cher".parse::<Algo>().unwrap_err().to_string();
        assert!(
            error.contains("cher-rnd") && error.contains("ambiguous"),
            "{error}"
        );
    }
}
