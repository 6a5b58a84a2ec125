//! `Problems`: what a spec check fills, one (field path, message) per broken rule, with the range rules that every
//! section's checks share.

/// One rule a spec breaks.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Problem {
    pub field: String,
    pub message: String,
}

#[derive(Debug, Default)]
pub(super) struct Problems(pub(super) Vec<(String, String)>);

impl Problems {
    pub(super) fn fail(&mut self, field: &str, message: String) {
        self.0.push((field.to_string(), message));
    }

    pub(super) fn positive(&mut self, field: &str, value: f64) {
        if !(value.is_finite() && value > 0.0) {
            self.fail(field, format!("must be a positive number, got {value}"));
        }
    }

    pub(super) fn non_negative(&mut self, field: &str, value: f64) {
        if !(value.is_finite() && value >= 0.0) {
            self.fail(field, format!("must be zero or positive, got {value}"));
        }
    }

    pub(super) fn at_least_one(&mut self, field: &str, value: usize) {
        if value == 0 {
            self.fail(field, "must be at least 1, got 0".to_string());
        }
    }

    pub(super) fn fraction(&mut self, field: &str, value: f64) {
        if !(value > 0.0 && value < 1.0) {
            self.fail(field, format!("must be strictly between 0 and 1, got {value}"));
        }
    }

    pub(super) fn probability(&mut self, field: &str, value: f64) {
        if !(0.0..=1.0).contains(&value) {
            self.fail(field, format!("must be in [0, 1], got {value}"));
        }
    }
}
