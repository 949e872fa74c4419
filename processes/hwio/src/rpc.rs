//! XML-RPC over the persistent HTTP connection.

use crate::http::{HttpClient, HttpEndpoint, HttpError, HttpStats};
use crate::xmlrpc::{self, Response, Value, XmlRpcError};
use std::time::Duration;

#[derive(Debug, thiserror::Error)]
pub enum RpcError {
    #[error("{method}: refused by the driver: introspection ({method}) is reported to power off a real controller")]
    Forbidden { method: String },
    #[error("{method}: {source}")]
    Transport { method: String, source: HttpError },
    #[error("{method}: undecodable answer: {source}")]
    Decode { method: String, source: XmlRpcError },
    #[error("{method}: cannot encode the call: {source}")]
    Encode { method: String, source: XmlRpcError },
    #[error("{method}: XML-RPC fault {code}: {message}")]
    Fault {
        method: String,
        code: i32,
        message: String,
    },
}

/// One XML-RPC endpoint with one connection.
pub struct RpcClient {
    http: HttpClient,
    timeout: Duration,
}

impl RpcClient {
    pub fn new(host: &str, port: u16, call_timeout: Duration) -> Self {
        Self {
            http: HttpClient::new(HttpEndpoint {
                host: host.into(),
                port,
                path: "/RPC2".into(),
                connect_timeout: call_timeout.min(Duration::from_secs(2)),
            }),
            timeout: call_timeout,
        }
    }

    pub fn call_timeout(&self) -> Duration {
        self.timeout
    }

    pub fn stats(&self) -> HttpStats {
        self.http.stats()
    }

    pub fn is_connected(&self) -> bool {
        self.http.is_connected()
    }

    pub fn disconnect(&mut self) {
        self.http.disconnect();
    }

    /// Calls `method`; `idempotent` calls (getters) may be repeated after a lost connection.
    pub fn call(&mut self, method: &str, params: &[Value], idempotent: bool) -> Result<Value, RpcError> {
        if method.starts_with("system.") {
            return Err(RpcError::Forbidden {
                method: method.into(),
            });
        }
        let body = xmlrpc::encode_call(method, params).map_err(|source| RpcError::Encode {
            method: method.into(),
            source,
        })?;
        let resp = self
            .http
            .post(body.as_bytes(), self.timeout, idempotent)
            .map_err(|source| RpcError::Transport {
                method: method.into(),
                source,
            })?;
        match xmlrpc::decode_response(&resp) {
            Ok(Response::Value(v)) => Ok(v),
            Ok(Response::Fault { code, message }) => Err(RpcError::Fault {
                method: method.into(),
                code,
                message,
            }),
            Err(source) => {
                // The stream may be out of step after a garbled answer: start afresh.
                self.http.disconnect();
                Err(RpcError::Decode {
                    method: method.into(),
                    source,
                })
            }
        }
    }
}
